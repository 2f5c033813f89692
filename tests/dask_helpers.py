"""A real Dask cluster for the run tests: `dask scheduler` and `dask worker` processes on 127.0.0.1.

With ``tls`` (a :class:`tests.tls_certs.TLSFileSet`) every member speaks TLS with those files,
as the README's cluster recipe starts them.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

DASK = Path(sys.executable).with_name("dask")


class Cluster:
    def __init__(self, tmp: Path, tls=None):
        self.tmp = tmp
        self.file = tmp / "scheduler.json"
        self.tls = tls
        self.tls_args = [] if tls is None else [
            "--tls-ca-file", str(tls.ca_file), "--tls-cert", str(tls.cert), "--tls-key", str(tls.key)]  # fmt: skip
        env = dict(os.environ, DASK_DISTRIBUTED__WORKER__DAEMON="False")
        self.env = env
        protocol = ["--protocol", "tls"] if tls is not None else []
        self.scheduler = subprocess.Popen(
            [str(DASK), "scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
             "--scheduler-file", str(self.file), *protocol, *self.tls_args],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env,
        )  # fmt: skip
        self.workers: list[subprocess.Popen] = []
        deadline = time.time() + 60
        while not self.file.exists() and time.time() < deadline:
            time.sleep(0.2)
        self.address = json.loads(self.file.read_text())["address"]
        assert self.address.startswith(("tls" if tls is not None else "tcp") + "://127.0.0.1:")

    def security(self):
        from distributed.security import Security

        if self.tls is None:
            return None
        return Security(tls_ca_file=str(self.tls.ca_file), tls_client_cert=str(self.tls.cert),
                        tls_client_key=str(self.tls.key), require_encryption=True)  # fmt: skip

    def add_worker(self, name: str) -> subprocess.Popen:
        w = subprocess.Popen(
            [str(DASK), "worker", "--scheduler-file", str(self.file), "--nthreads", "1", "--no-nanny",
             "--no-dashboard", "--name", name, "--host", "127.0.0.1", *self.tls_args],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=self.env,
        )  # fmt: skip
        self.workers.append(w)
        return w

    def wait_workers(self, n: int) -> None:
        from dask.distributed import Client

        with Client(self.address, timeout="30s", security=self.security()) as c:
            c.wait_for_workers(n, timeout=60)

    def close(self) -> None:
        for p in self.workers + [self.scheduler]:
            if p.poll() is None:
                p.kill()
            p.wait(timeout=20)
