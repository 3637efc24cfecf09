"""Real ``objmap serve`` subprocesses on loopback, for tests that need a whole process."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import IO

import httpx
import pytest

TOKEN = "subprocess-test-admin-token"
OBJMAP = Path(sys.executable).with_name("objmap")
START_TIMEOUT = 30.0


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class Server:
    """One ``objmap serve`` subprocess on a data directory; its log goes to a file."""

    def __init__(self, root: Path, name: str) -> None:
        self.root = root
        self.name = name
        self.database_url = f"sqlite:///{root / 'objmap.db'}"
        self.proc: subprocess.Popen[bytes] | None = None
        self.log: IO[bytes] | None = None
        self.port = 0
        self.starts = 0
        self.env: dict[str, str] = {}  # more OBJMAP_* settings for the next starts

    @property
    def base_url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    def log_tail(self) -> str:
        path = self.root / f"server-{self.starts}.log"
        return path.read_text(errors="replace")[-4000:] if path.exists() else ""

    def start(self, *, worker: bool = True, wait: bool = True) -> None:
        assert self.proc is None
        self.starts += 1
        self.port = _free_port()
        env = {k: v for k, v in os.environ.items() if not k.startswith("OBJMAP_")}
        env.update({
            "OBJMAP_DATA_DIR": str(self.root / "data"),
            "OBJMAP_DATABASE_URL": self.database_url,
            "OBJMAP_ADMIN_TOKEN": TOKEN,
            "OBJMAP_WORKER_POLL_SECONDS": "0.1",
            "PYTHONUNBUFFERED": "1",
        })
        env.update(self.env)
        args = [str(OBJMAP), "serve", "--host", "127.0.0.1", "--port", str(self.port)]
        if not worker:
            args.append("--no-worker")
        self.log = (self.root / f"server-{self.starts}.log").open("wb")
        self.proc = subprocess.Popen(args, env=env, cwd=self.root, stdout=self.log,
                                     stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
        if wait:
            self.wait_ready()

    def wait_ready(self) -> None:
        assert self.proc is not None
        deadline = time.monotonic() + START_TIMEOUT
        while True:
            if self.proc.poll() is not None:
                pytest.fail(f"{self.name} exited with {self.proc.returncode}:\n{self.log_tail()}")
            try:
                if httpx.get(f"{self.base_url}/healthz", timeout=1.0).status_code == 200:
                    return
            except httpx.TransportError:
                pass
            if time.monotonic() > deadline:
                pytest.fail(f"{self.name} not up after {START_TIMEOUT} s:\n{self.log_tail()}")
            time.sleep(0.1)

    def stop(self, sig: signal.Signals = signal.SIGTERM) -> int:
        """Send ``sig`` and wait for the process; SIGKILL if it outstays 15 s."""
        assert self.proc is not None and self.log is not None
        proc, self.proc = self.proc, None
        if proc.poll() is None:
            proc.send_signal(sig)
            try:
                proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout=15)
        self.log.close()
        self.log = None
        return int(proc.returncode)

    def client(self) -> httpx.Client:
        return httpx.Client(base_url=self.base_url, timeout=30.0,
                            headers={"Authorization": f"Bearer {TOKEN}"})


@pytest.fixture
def servers(tmp_path: Path) -> Iterator[Callable[[str], Server]]:
    """Make servers; whatever is still running at the end is killed."""
    made: list[Server] = []

    def make(name: str) -> Server:
        root = tmp_path / name
        root.mkdir()
        made.append(Server(root, name))
        return made[-1]

    yield make
    for server in made:
        if server.proc is not None:
            server.stop(signal.SIGKILL)
