"""What the README's first command runs (after installing): ``objmap demo`` fills a demo
site, prints the admin token and copy-paste ``curl`` commands, and serves. Each printed
command is run as printed (with the real curl, against the real server on loopback) and
must answer what it says."""

from __future__ import annotations

import json
import os
import shlex
import shutil
import subprocess
import time
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from tests.servers import OBJMAP, _free_port

TIMEOUT_S = 120.0


def test_the_demo_prints_commands_that_work(tmp_path: Path) -> None:
    if shutil.which("curl") is None:
        pytest.skip("curl is not installed: the demo's printed commands cannot be run")
    port = _free_port()
    env = {k: v for k, v in os.environ.items() if not k.startswith("OBJMAP_")}
    env.update({"OBJMAP_DATA_DIR": str(tmp_path / "objmap-data"), "COLUMNS": "400",
                "PYTHONUNBUFFERED": "1"})
    log = (tmp_path / "demo.log").open("w+")
    proc = subprocess.Popen([str(OBJMAP), "demo", "--port", str(port)], env=env,
                            cwd=tmp_path, stdout=log, stderr=subprocess.STDOUT,
                            stdin=subprocess.DEVNULL, text=True)
    try:
        commands = _printed_commands(proc, tmp_path / "demo.log")
        token = next(line.split(": ", 1)[1].strip() for line in
                     (tmp_path / "demo.log").read_text().splitlines()
                     if line.startswith("admin token: "))
        assert len(token) >= 32
        assert len(commands) == 4, commands
        answers = [_curl(c, tmp_path) for c in commands]
    finally:
        proc.terminate()
        proc.wait(timeout=30)
        log.close()

    diff, since, objects, _ = answers
    for doc in (json.loads(diff), json.loads(since)):
        assert set(doc) >= {"site", "from", "to", "changes", "counts"}, doc
        assert doc["site"] == "demo" and doc["changes"], doc
    listed = json.loads(objects)
    assert isinstance(listed, list) and len(listed) > 10
    assert {"id", "label", "position", "probability", "state"} <= set(listed[0])
    picture = ET.parse(tmp_path / "changes.svg").getroot()
    assert picture.tag == "{http://www.w3.org/2000/svg}svg"


def _printed_commands(proc: subprocess.Popen[str], log: Path) -> list[str]:
    """The ``curl`` lines, once the demo has printed them and the server answers."""
    deadline = time.monotonic() + TIMEOUT_S
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            pytest.fail(f"objmap demo exited with {proc.returncode}:\n{log.read_text()[-3000:]}")
        text = log.read_text()
        commands = [line.strip() for line in text.splitlines() if line.startswith("curl ")]
        if len(commands) == 4 and "Uvicorn running" in text:
            return commands
        time.sleep(0.2)
    pytest.fail(f"objmap demo printed no commands in {TIMEOUT_S} s:\n{log.read_text()[-3000:]}")


def _curl(command: str, cwd: Path) -> str:
    args = shlex.split(command)
    assert args[0] == "curl"
    done = subprocess.run([*args, "--fail-with-body", "--max-time", "30"], cwd=cwd,
                          capture_output=True, text=True, timeout=60, check=False)
    assert done.returncode == 0, (command, done.stdout[-500:], done.stderr[-500:])
    return done.stdout
