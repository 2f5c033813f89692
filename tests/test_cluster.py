"""`scenesem run` lets no one in: a local cluster on loopback only, TLS to real clusters (issue 14).

The socket checks read the operating system's table of listening sockets (psutil,
a dependency of distributed) for the run's whole process tree while frames are
being computed. The TLS cluster is real `dask scheduler` / `dask worker`
processes with certificates made here; frames are tiny (96x54, 2 spp).
"""

from __future__ import annotations

import ipaddress
import os
import socket
import subprocess
import sys
import urllib.request

import psutil
import pytest

from semantics_cli.pipeline.cluster import (
    ClusterConfig,
    ClusterError,
    RunCluster,
    TLSFiles,
    address_host,
    dashboard_warning,
    parse_dashboard,
    plain_address_warning,
)
from semantics_cli.pipeline.run import RunConfig, run_pipeline
from tests.conftest import TABLE
from tests.dask_helpers import DASK, Cluster
from tests.tls_certs import make_ca, make_leaf, make_tls_files

SCENESEM = os.path.join(os.path.dirname(sys.executable), "scenesem")
OPTS = dict(frames="1-2", encode=dict(bits=8, resolution=(96, 54)), render=dict(spp=2, max_depth=3), retries=0)
CLI_OPTS = ["--frames", "1-2", "--bits", "8", "--resolution", "96x54", "--spp", "2", "--max-depth", "3"]

pytestmark = pytest.mark.skipif(not DASK.exists(), reason="dask CLI not installed")


# ------------------------------------------------------------- socket table
def listening(pid: int) -> list[tuple[int, str, int]]:
    """(pid, ip, port) of every LISTEN socket of ``pid`` and its descendants, from the OS's socket table."""
    root = psutil.Process(pid)
    found = []
    for proc in [root, *root.children(recursive=True)]:
        try:
            conns = (proc.net_connections if hasattr(proc, "net_connections") else proc.connections)(kind="inet")
        except (psutil.NoSuchProcess, psutil.AccessDenied):
            continue
        found += [(proc.pid, c.laddr.ip, c.laddr.port) for c in conns if c.status == psutil.CONN_LISTEN]
    return found


def exposed(sockets) -> list[tuple[int, str, int]]:
    """The sockets of ``sockets`` that listen on something else than 127.0.0.0/8 or ::1."""
    return [s for s in sockets if not ipaddress.ip_address(s[1].split("%")[0]).is_loopback]


def test_the_check_flags_a_socket_on_every_interface():
    with socket.socket() as wide, socket.socket() as narrow:
        wide.bind(("0.0.0.0", 0))
        narrow.bind(("127.0.0.1", 0))
        wide.listen()
        narrow.listen()
        mine = listening(os.getpid())
        ports = {s[2] for s in mine}
        assert {wide.getsockname()[1], narrow.getsockname()[1]} <= ports  # both read back from the OS
        flagged = exposed(mine)
        assert [s[2] for s in flagged if s[2] in ports] and wide.getsockname()[1] in {s[2] for s in flagged}
        assert narrow.getsockname()[1] not in {s[2] for s in flagged}


@pytest.mark.parametrize("mode", ["default", "dashboard", "tls"])
def test_local_run_listens_on_loopback_only(tmp_path, mode):
    tls = None
    if mode == "tls":
        files = make_tls_files(tmp_path / "certs")
        tls = TLSFiles(files.ca_file, files.cert, files.key)
    seen: list[list] = []
    pages: list[int] = []
    report_box: dict = {}

    def during(n=1, total=None, info=None):  # called while the cluster computes: take the socket table then
        seen.append(listening(os.getpid()))
        if mode == "dashboard" and not pages:
            link = report_box.get("link")
            if link:
                pages.append(urllib.request.urlopen(link, timeout=20).status)

    def announce(line):
        if line.startswith("dashboard: "):
            report_box["link"] = line.split(" ", 1)[1]

    cfg = RunConfig.of(TABLE, tmp_path / "out", workers=2, dashboard="" if mode == "dashboard" else None, tls=tls,
                       **OPTS)  # fmt: skip
    rep = run_pipeline(cfg, during, announce)
    assert rep.exit_code == 0, [f.error for f in rep.frames]
    assert len(seen) == 3  # after the workers came up, then once per frame
    for sockets in seen:
        assert not exposed(sockets), sockets
        # the scheduler and nannies in this process, and each of the 2 worker processes, were really seen
        assert len({pid for pid, _, _ in sockets if pid != os.getpid()}) >= 2
        assert any(pid == os.getpid() for pid, _, _ in sockets)
    assert rep.scheduler.startswith("tls://127.0.0.1:" if mode == "tls" else "tcp://127.0.0.1:")
    assert rep.tls == (mode == "tls")
    if mode == "dashboard":
        assert rep.dashboard and rep.dashboard.startswith("http://127.0.0.1:") and pages == [200]
        port = int(rep.dashboard.split(":")[2].split("/")[0])
        assert any(s[2] == port and s[1] == "127.0.0.1" for s in seen[0])
    else:
        assert rep.dashboard is None


def test_dashboard_addresses():
    assert parse_dashboard("") == "127.0.0.1:0"
    assert parse_dashboard(None) == "127.0.0.1:0"
    assert parse_dashboard("8787") == "127.0.0.1:8787"
    assert parse_dashboard(":8787") == "127.0.0.1:8787"  # Dask itself would take ':8787' as every interface
    assert parse_dashboard("0.0.0.0:8787") == "0.0.0.0:8787"
    assert parse_dashboard("localhost:0") == "localhost:0"
    for bad in ("host", "1:2:x", "127.0.0.1:99999", "[::1]:8787"):
        with pytest.raises(ClusterError, match="--dashboard"):
            parse_dashboard(bad)
    with pytest.raises(ClusterError, match="local cluster"):
        ClusterConfig(scheduler="tcp://127.0.0.1:8786", dashboard="")
    assert dashboard_warning("127.0.0.1:0") is None and dashboard_warning("localhost:8787") is None
    assert "anyone who can reach this machine" in dashboard_warning("0.0.0.0:8787")
    assert dashboard_warning("192.0.2.7:8787")


def test_plain_addresses_to_other_hosts_are_warned_about():
    assert address_host("tls://[::1]:8786") == "::1" and address_host("head:8786") == "head"
    for quiet in ("tcp://127.0.0.1:8786", "tcp://127.0.0.2:8786", "tcp://localhost:8786", "tcp://[::1]:8786",
                  "tls://192.0.2.7:8786"):  # fmt: skip
        assert plain_address_warning(quiet) is None, quiet
    for loud in ("tcp://192.0.2.7:8786", "192.0.2.7:8786", "tcp://head.invalid:8786"):
        w = plain_address_warning(loud)
        assert w and "unauthenticated and unencrypted" in w and "\n" not in w, loud


def test_unreachable_plain_scheduler_warns_then_fails_in_one_line():
    warnings: list[str] = []
    # 192.0.2.0/24 is TEST-NET-1: never routed, so the connection fails (at once or after the timeout)
    with pytest.raises(ClusterError, match=r"cannot connect to the Dask scheduler at tcp://192\.0\.2\.7:8786") as err:
        with RunCluster(ClusterConfig(scheduler="tcp://192.0.2.7:8786", timeout=2), warnings.append):
            pass
    assert "\n" not in str(err.value)
    assert len(warnings) == 1 and "unauthenticated" in warnings[0]


# ---------------------------------------------------------------- TLS cluster
@pytest.fixture(scope="module")
def tls_cluster(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("tls")
    files = make_tls_files(tmp / "certs")
    c = Cluster(tmp, tls=files)
    c.add_worker("a")
    c.wait_workers(1)
    yield c
    c.close()


def _cli(args, env=None):
    return subprocess.run([SCENESEM, "run", str(TABLE), *args], capture_output=True, text=True, timeout=300,
                          env=dict(os.environ, **(env or {})))  # fmt: skip


def test_run_through_a_tls_cluster_verifies(tls_cluster, tmp_path):
    f = tls_cluster.tls
    opts = dict(OPTS, frames="119-121")  # 121 is past the stage's end: one warning, frames still legal
    cfg = RunConfig.of(TABLE, tmp_path / "out", scheduler=tls_cluster.address,
                       tls=TLSFiles(f.ca_file, f.cert, f.key), **opts)  # fmt: skip
    rep = run_pipeline(cfg)
    assert rep.exit_code == 0, [fr.error for fr in rep.frames]
    assert rep.tls and rep.scheduler == tls_cluster.address
    assert [fr.status for fr in rep.frames] == ["done"] * 3 and all(fr.verified for fr in rep.frames)
    ranges = [w for w in rep.warnings if "time range 1..120" in w]
    assert len(ranges) == 1 and "(121)" in ranges[0]  # said once; the table's glass opacity line beside it
    assert len(rep.warnings) == 2 and any("smooth clear glass" in w for w in rep.warnings)


def test_cli_takes_tls_from_dask_environment(tls_cluster, tmp_path):
    f = tls_cluster.tls
    env = {"DASK_DISTRIBUTED__COMM__TLS__CA_FILE": str(f.ca_file),
           "DASK_DISTRIBUTED__COMM__TLS__CLIENT__CERT": str(f.cert),
           "DASK_DISTRIBUTED__COMM__TLS__CLIENT__KEY": str(f.key),
           "DASK_DISTRIBUTED__COMM__REQUIRE_ENCRYPTION": "True"}  # fmt: skip
    res = _cli(["-o", str(tmp_path / "out"), *CLI_OPTS, "--scheduler", tls_cluster.address], env)
    assert res.returncode == 0, res.stderr
    assert "2/2 frames verified" in res.stdout


@pytest.mark.parametrize("client", ["no certificates", "another CA", "a certificate of another CA"])
def test_cli_without_the_right_certificates_is_refused(tls_cluster, tmp_path, client):
    f = tls_cluster.tls
    other = make_ca(tmp_path / "other", "another CA")
    other_cert, other_key = make_leaf(tmp_path / "other", other)
    tls = {
        "no certificates": [],
        "another CA": ["--tls-ca-file", str(other[2]), "--tls-cert", str(other_cert), "--tls-key", str(other_key)],
        "a certificate of another CA": ["--tls-ca-file", str(f.ca_file), "--tls-cert", str(other_cert),
                                        "--tls-key", str(other_key)],
    }[client]  # fmt: skip
    out = tmp_path / "out"
    args = ["-o", str(out), *CLI_OPTS, "--scheduler", tls_cluster.address, *tls]
    if client == "another CA":  # a real process: exit code and stderr as a shell sees them
        res = _cli(args)
        code, stderr = res.returncode, res.stderr
    else:
        from click.testing import CliRunner

        from semantics_cli.cli.app import cli

        res = CliRunner().invoke(cli, ["run", str(TABLE), *args])
        code, stderr = res.exit_code, res.stderr
    assert code == 1, stderr
    lines = stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("Error: "), stderr
    assert "Traceback" not in stderr
    expect = {"no certificates": "needs TLS certificates",
              "another CA": "TLS handshake failed: the scheduler's certificate is not signed by the CA this client",
              "a certificate of another CA": "TLS handshake failed: the scheduler refused this client's certificate",
              }[client]  # fmt: skip
    assert expect in lines[0] and tls_cluster.address in lines[0]
    assert not (out / "renders").exists() and not list(out.glob("*.usda"))  # refused before any work


def test_plain_tcp_to_a_tls_scheduler_is_a_clear_error(tls_cluster):
    plain = tls_cluster.address.replace("tls://", "tcp://")
    with pytest.raises(ClusterError, match="cannot connect to the Dask scheduler.*does the scheduler require tls") as err:
        with RunCluster(ClusterConfig(scheduler=plain, timeout=5)):
            pass
    assert "\n" not in str(err.value)


def test_tls_files_need_a_tls_address(tmp_path):
    files = make_tls_files(tmp_path)
    tls = TLSFiles(files.ca_file, files.cert, files.key)
    with pytest.raises(ClusterError, match="use tls://"):
        ClusterConfig(scheduler="tcp://127.0.0.1:8786", tls=tls)
    assert ClusterConfig(scheduler="127.0.0.1:8786", tls=tls).scheduler == "tls://127.0.0.1:8786"
    with pytest.raises(ClusterError, match="no such file"):
        ClusterConfig(scheduler="tls://127.0.0.1:8786", tls=TLSFiles(tmp_path / "missing.pem", files.cert))
    bad = tmp_path / "bad.pem"
    bad.write_text("not a certificate\n")
    with pytest.raises(ClusterError, match="cannot load the TLS certificates"):
        with RunCluster(ClusterConfig(scheduler="tls://127.0.0.1:1", tls=TLSFiles(files.ca_file, bad, files.key))):
            pass


def test_cli_option_clashes_are_usage_errors(tmp_path):
    from click.testing import CliRunner

    from semantics_cli.cli.app import cli

    files = make_tls_files(tmp_path / "certs")
    base = ["run", str(TABLE), "-o", str(tmp_path / "out")]
    cases = {
        "--dashboard is for the local cluster": ["--scheduler", "tcp://127.0.0.1:8786", "--dashboard"],
        "--tls-ca-file and --tls-cert go together": ["--tls-ca-file", str(files.ca_file)],
        "use tls://": ["--scheduler", "tcp://127.0.0.1:8786", "--tls-ca-file", str(files.ca_file),
                       "--tls-cert", str(files.cert), "--tls-key", str(files.key)],
        "expected [HOST:]PORT": ["--dashboard", "somewhere"],
        "expected [SCHEME://]HOST:PORT": ["--scheduler", "head"],
        "unknown scheme http://": ["--scheduler", "http://head:8786"],
    }  # fmt: skip
    for message, args in cases.items():
        res = CliRunner().invoke(cli, base + args)
        assert res.exit_code == 2 and message in res.output, (args, res.output)
    assert not (tmp_path / "out").exists()
