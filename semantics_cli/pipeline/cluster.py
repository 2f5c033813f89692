"""The Dask cluster of ``scenesem run``: a local one only this machine can reach, or an existing one.

Local cluster (no ``scheduler``)
    A ``LocalCluster`` with one single-threaded worker process per core. The
    scheduler, the nannies, the workers and their HTTP servers all listen on
    127.0.0.1. The dashboard is off unless asked for (:func:`parse_dashboard`:
    127.0.0.1 and a free port by default). Dask's own default, ``":8787"``,
    listens on every interface, so anyone who can reach the machine can browse
    the run's tasks, logs and workers.
Existing cluster (``scheduler`` = its address)
    ``tls://HOST:PORT`` connects with Dask's TLS :class:`distributed.security.Security`
    (mutual TLS: the client shows a certificate signed by the CA the scheduler
    trusts, and checks the scheduler's against the same CA). The files come from
    :class:`TLSFiles`, else from Dask's own configuration, as ``dask worker``
    reads it: ``distributed.comm.tls.ca-file``, ``...client.cert``,
    ``...client.key`` in a Dask YAML file or as ``DASK_DISTRIBUTED__COMM__TLS__CA_FILE``,
    ``DASK_DISTRIBUTED__COMM__TLS__CLIENT__CERT``, ``DASK_DISTRIBUTED__COMM__TLS__CLIENT__KEY``.
    A plain ``tcp://`` address works, but on another host it is neither
    authenticated nor encrypted (anyone who reaches that scheduler can run code
    on its workers, which read and write the shared output folder): a warning
    says so.
TLS files without a scheduler
    The local cluster uses TLS too: every member presents the same certificate.

A refused handshake fails at once; an unreachable scheduler after ``timeout`` seconds.
"""

from __future__ import annotations

import ipaddress
import re
import socket
import threading
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from semantics_cli.errors import ScenesemError

#: The host every local listener binds to.
LOOPBACK = "127.0.0.1"
#: ``--dashboard`` without a value: loopback and a free port.
DEFAULT_DASHBOARD = f"{LOOPBACK}:0"
_SECURE_SCHEMES = ("tls", "wss")
_PLAIN_SCHEMES = ("tcp", "ws")

Warn = Callable[[str], None]


class ClusterError(ScenesemError):
    """The Dask cluster cannot be started or reached, or its options do not fit together."""


@dataclass(frozen=True)
class TLSFiles:
    """PEM files for Dask's TLS: the CA to trust, this node's certificate and its key.

    ``key`` may be left out when the certificate file holds the key as well.
    """

    ca_file: Path
    cert: Path
    key: Path | None = None


@dataclass(frozen=True)
class ClusterConfig:
    """Where ``scenesem run`` computes (see the module docstring).

    scheduler : str or None
        Address of an existing scheduler (``tls://head:8786``, ``tcp://10.0.0.5:8786``);
        None starts a local cluster.
    workers : int
        Local worker processes (0 = one per core); ignored with ``scheduler``.
    dashboard : str or None
        ``HOST:PORT`` of the local cluster's dashboard (port 0 = a free one); None = off.
    tls : TLSFiles or None
        Certificates; None uses Dask's configured security.
    timeout : float
        Seconds to wait for a scheduler to answer.
    """

    scheduler: str | None = None
    workers: int = 0
    dashboard: str | None = None
    tls: TLSFiles | None = None
    timeout: float = 10.0

    def __post_init__(self):
        if self.dashboard is not None:
            object.__setattr__(self, "dashboard", parse_dashboard(self.dashboard))
            if self.scheduler:
                raise ClusterError("--dashboard is for the local cluster; an existing scheduler serves its own")
        if self.scheduler:
            if self.tls is not None and "://" not in self.scheduler:  # head:8786 with certificates: tls://head:8786
                object.__setattr__(self, "scheduler", f"tls://{self.scheduler}")
            check_address(self.scheduler)
            scheme = _scheme(self.scheduler)
            if self.tls is not None and scheme not in _SECURE_SCHEMES:
                raise ClusterError(f"TLS certificates were given, but the scheduler address {self.scheduler} is "
                                   f"plain {scheme}://: use tls://")  # fmt: skip
        if self.tls is not None:
            for what, p in (("--tls-ca-file", self.tls.ca_file), ("--tls-cert", self.tls.cert),
                            ("--tls-key", self.tls.key)):  # fmt: skip
                if p is not None and not Path(p).is_file():
                    raise ClusterError(f"{what} {p}: no such file")


# ------------------------------------------------------------------ addresses
def _scheme(address: str) -> str:
    if "://" in address:
        return address.split("://", 1)[0].lower()
    import dask
    import distributed  # noqa: F401 - loads distributed's defaults into Dask's configuration

    return str(dask.config.get("distributed.comm.default-scheme", default=None) or "tcp")


def check_address(address: str) -> None:
    """Refuse a scheduler address that is not ``[SCHEME://]HOST:PORT`` with a scheme Dask speaks."""
    from distributed.comm.addressing import parse_host_port

    scheme = _scheme(address)
    if scheme not in known_schemes():
        raise ClusterError(f"--scheduler {address!r}: unknown scheme {scheme}:// (choose from "
                           f"{', '.join(s + '://' for s in known_schemes())})")  # fmt: skip
    if scheme not in _SECURE_SCHEMES + _PLAIN_SCHEMES:
        return  # inproc://, ucx://, ...: Dask checks those
    try:
        host, _ = parse_host_port(address.split("://", 1)[-1])
    except ValueError:
        host = None
    if not host:
        raise ClusterError(f"--scheduler {address!r}: expected [SCHEME://]HOST:PORT, e.g. tls://head:8786")


def known_schemes() -> list[str]:
    """The address schemes this Dask installation speaks (tcp, tls, ws, wss, ucx, inproc, ...)."""
    from distributed.comm.registry import backends

    return sorted(backends)


def address_host(address: str) -> str:
    """The host part of a Dask address: ``tls://[::1]:8786`` -> ``::1``, ``head:8786`` -> ``head``."""
    loc = address.split("://", 1)[-1].split("/", 1)[0]
    if loc.startswith("["):
        return loc[1:].split("]", 1)[0]
    return loc.rsplit(":", 1)[0] if loc.count(":") == 1 else loc


def is_loopback(host: str) -> bool:
    """True when every address ``host`` resolves to is a loopback one (127.0.0.0/8, ::1)."""
    try:
        return ipaddress.ip_address(host.split("%", 1)[0]).is_loopback
    except ValueError:
        pass
    try:
        infos = socket.getaddrinfo(host, None)
    except OSError:
        return False
    return bool(infos) and all(ipaddress.ip_address(i[4][0].split("%", 1)[0]).is_loopback for i in infos)


def plain_address_warning(address: str) -> str | None:
    """The warning for a scheduler reached in the clear from another host, else None."""
    scheme = _scheme(address)
    if scheme not in _PLAIN_SCHEMES or is_loopback(address_host(address)):
        return None
    return (f"the Dask scheduler at {address} is reached over plain {scheme}://, unauthenticated and unencrypted: "
            f"anyone who can reach it can run code on its workers (use tls://, see the README's cluster section)")  # fmt: skip


def parse_dashboard(value: str | None) -> str:
    """``--dashboard`` value -> ``HOST:PORT``: empty -> 127.0.0.1 and a free port; ``PORT`` or ``:PORT`` -> on 127.0.0.1.

    Raises ClusterError for anything else than ``[HOST:]PORT`` (Dask's dashboard takes IPv4 hosts and names only).
    """
    text = (value or "").strip()
    if not text:
        return DEFAULT_DASHBOARD
    host, _, port = text.rpartition(":")
    if not port.isdigit() or not 0 <= int(port) <= 65535 or ":" in host or "[" in host:
        raise ClusterError(f"--dashboard {value!r}: expected [HOST:]PORT, e.g. 127.0.0.1:8787")
    return f"{host or LOOPBACK}:{int(port)}"


def dashboard_warning(address: str) -> str | None:
    """The warning for a dashboard that other machines can reach, else None."""
    host = address.rsplit(":", 1)[0]
    if host == "0.0.0.0" or not is_loopback(host):
        return (f"the dashboard listens on {address}: anyone who can reach this machine there can see the run's "
                f"tasks, logs and workers")  # fmt: skip
    return None


# ------------------------------------------------------------------- security
def make_security(tls: TLSFiles | None, local: bool):
    """Dask's ``Security``: from ``tls`` (encryption required), else from Dask's configuration."""
    from distributed.security import Security

    if tls is None:
        return Security()
    files = dict(ca=str(tls.ca_file), cert=str(tls.cert), key=str(tls.key) if tls.key else None)
    roles = ("client", "scheduler", "worker") if local else ("client",)
    kwargs = {}
    for role in roles:
        kwargs[f"tls_{role}_cert"] = files["cert"]
        kwargs[f"tls_{role}_key"] = files["key"]
    return Security(require_encryption=True, tls_ca_file=files["ca"], **kwargs)


def _check_security(security, address: str | None) -> None:
    """Load the certificates now, so a bad file is one clear error rather than a failed connection."""
    import ssl

    wants_tls = address is not None and _scheme(address) in _SECURE_SCHEMES
    if wants_tls and not (security.tls_ca_file and security.tls_client_cert):
        raise ClusterError(
            f"{address} needs TLS certificates: pass --tls-ca-file, --tls-cert and --tls-key (or set Dask's "
            f"distributed.comm.tls.ca-file and distributed.comm.tls.client.cert/key)"
        )
    if not (security.tls_ca_file or security.tls_client_cert):
        return
    try:
        security.get_connection_args("client")
    except (OSError, ssl.SSLError, ValueError) as exc:
        reason = getattr(exc, "strerror", None) or str(exc).strip() or type(exc).__name__
        raise ClusterError(f"cannot load the TLS certificates: {reason} (CA {security.tls_ca_file}, certificate "
                           f"{security.tls_client_cert}, key {security.tls_client_key})") from None  # fmt: skip


def _connect_error(address: str, exc: BaseException) -> ClusterError:
    """One line saying why the client could not reach ``address``.

    Under TLS 1.3 the server checks the client's certificate after the client
    has finished its side of the handshake, so a refused certificate shows up
    as an "unknown CA" alert or as the connection closing mid-handshake.
    """
    import ssl

    chain, e = [], exc
    while e is not None and len(chain) < 8:
        chain.append(e)
        e = e.__cause__ or e.__context__
    text = " ".join(f"{type(e).__name__}: {e}" for e in chain)
    hint = " (check --tls-ca-file, --tls-cert and --tls-key: the scheduler and this client must trust one CA)"
    scheme = _scheme(address)
    if any(isinstance(e, ssl.SSLCertVerificationError) for e in chain) or "certificate does not match" in text:
        why = "TLS handshake failed: the scheduler's certificate is not signed by the CA this client trusts" + hint
    elif scheme in _SECURE_SCHEMES and any(k in text for k in ("SSL", "EOF", "Connection reset", "CommClosed")):
        why = "TLS handshake failed: the scheduler refused this client's certificate" + hint
    elif scheme in _PLAIN_SCHEMES and ("reset by peer" in text or "WRONG_VERSION" in text):
        why = "the connection was reset (does the scheduler require tls://?)"
    else:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        why = re.sub(r"^in <[^>]*>: ", "", first)
    return ClusterError(f"cannot connect to the Dask scheduler at {address}: {why}")


# -------------------------------------------------------------------- cluster
class RunCluster:
    """A connected Dask client and, without ``scheduler``, the local cluster it owns (a context manager).

    After entering: ``client``, ``address`` (the scheduler's), ``dashboard`` (a link, or
    None), ``workers`` (expected local workers, or those connected), ``tls``.
    """

    def __init__(self, cfg: ClusterConfig, warn: Warn | None = None):
        self.cfg = cfg
        self.warn = warn or (lambda message: None)
        self.client = None
        self.cluster = None
        self.address: str | None = None
        self.dashboard: str | None = None
        self.workers = 0
        self.tls = False

    def __enter__(self) -> RunCluster:
        try:
            if self.cfg.scheduler:
                self._connect()
            else:
                self._start_local()
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def start_in_background(self, then: Callable[[RunCluster], object] | None = None) -> Callable[[bool], None]:
        """Start (as entering the context does) in a thread, then call ``then(self)`` there; returns ``wait``.

        A local cluster's workers take about a second to start, in processes of
        their own: the caller works meanwhile. ``wait()`` joins the thread and
        raises what the start raised (``wait(False)`` only joins, for a caller
        that is failing already and closes the cluster next).
        """
        error: list[BaseException] = []

        def start() -> None:
            try:
                self.__enter__()
                if then is not None:
                    then(self)
            except BaseException as exc:  # noqa: BLE001 - handed to the caller by wait()
                error.append(exc)

        thread = threading.Thread(target=start, name="scenesem-cluster-start")
        thread.start()

        def wait(raise_error: bool = True) -> None:
            thread.join()
            if error and raise_error:
                raise error[0]

        return wait

    def close_in_background(self) -> threading.Thread:
        """Close the client and the local cluster in a thread, returned for joining (the workers take a few tenths
        of a second to stop: the caller writes its last files meanwhile); the context's exit then does nothing."""
        client, cluster = self.client, self.cluster
        self.client = self.cluster = None

        def close() -> None:
            if client is not None:
                client.close()
            if cluster is not None:
                cluster.close()

        thread = threading.Thread(target=close, name="scenesem-cluster-close")
        thread.start()
        return thread

    def close(self) -> None:
        if self.client is not None:
            self.client.close()
            self.client = None
        if self.cluster is not None:
            self.cluster.close()
            self.cluster = None

    def _connect(self) -> None:
        from dask.distributed import Client

        cfg = self.cfg
        security = make_security(cfg.tls, local=False)
        address = cfg.scheduler
        if "://" not in address and security.require_encryption:
            address = f"tls://{address}"
        _check_security(security, address)
        if security.require_encryption and _scheme(address) not in _SECURE_SCHEMES:
            raise ClusterError(f"Dask's configuration requires encryption (distributed.comm.require-encryption), "
                               f"but {address} is plain {_scheme(address)}://: use tls://")  # fmt: skip
        warning = plain_address_warning(address)
        if warning:
            self.warn(warning)
        try:
            self.client = Client(address, security=security, timeout=f"{cfg.timeout}s")
        except (OSError, TimeoutError) as exc:
            raise _connect_error(address, exc) from None
        self.address = address
        self.tls = _scheme(address) in _SECURE_SCHEMES
        self.workers = len(self.client.scheduler_info().get("workers", {}))

    def _start_local(self) -> None:
        import importlib.util
        import os

        from dask.distributed import Client, LocalCluster

        cfg = self.cfg
        security = make_security(cfg.tls, local=True)
        _check_security(security, None)
        if cfg.dashboard is not None:
            if importlib.util.find_spec("bokeh") is None:
                raise ClusterError("--dashboard needs bokeh: pip install 'bokeh>=3.1'")
            warning = dashboard_warning(cfg.dashboard)
            if warning:
                self.warn(warning)
        self.workers = cfg.workers or (os.cpu_count() or 1)
        # dashboard off: the scheduler's HTTP server (health, metrics) still listens, on loopback and a free port
        http = {} if cfg.dashboard is not None else {"dashboard_address": f"{LOOPBACK}:0"}
        self.cluster = LocalCluster(
            n_workers=self.workers, threads_per_worker=1, processes=True, host=LOOPBACK,
            dashboard_address=cfg.dashboard, worker_dashboard_address=None, scheduler_kwargs=http,
            security=security, protocol="tls://" if security.require_encryption else "tcp://",
            silence_logs=50,  # CRITICAL: failed tasks are reported per frame (run.json), not as worker tracebacks
        )  # fmt: skip
        self.client = Client(self.cluster, security=security)
        self.address = self.cluster.scheduler_address
        self.tls = self.address.startswith("tls://")
        if cfg.dashboard is not None:
            port = self.client.scheduler_info().get("services", {}).get("dashboard")
            host = cfg.dashboard.rsplit(":", 1)[0]
            shown = LOOPBACK if host == "0.0.0.0" else host
            self.dashboard = f"http://{shown}:{port}/status" if port else None

    def wait_for_workers(self, timeout: float = 120) -> None:
        """Wait for the local cluster's workers (an existing cluster's come and go as they please)."""
        if self.cluster is not None:
            self.client.wait_for_workers(self.workers, timeout=timeout)
