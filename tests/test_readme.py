"""Every command line of README.md runs as written, on the simulated cell.

Issue 16: the README's ``motioncal export ... --format opencv`` failed. This test
extracts every line of the README's ``sh`` blocks and runs it, in the README's
order, with these substitutions only (what a test cannot have):

- the placeholders name what the commands before made: ``JOBDIR`` the job
  directory the first ``calibrate`` printed, ``OBS.json`` / ``RESULT.json`` its
  observations and result, ``POSES.json`` the plan ``plan --json`` printed,
  ``DIR`` a new directory, ``IMPORTED.json`` a new file;
- an address nobody serves here (the README's ``ur://192.168.1.10``) is a UR
  controller emulator on a free loopback address, and the emulator's own
  ``--host`` a free loopback address (other test runs may hold the README's);
- the data directory and the service's port come from the environment
  (``MOTIONCAL_DATA_DIR``, ``MOTIONCAL_PORT``: a temporary directory, a free port),
  which the commands read as they would on the operator's machine.

A camera that is not here (``oak://``) must fail in one line naming it, with exit
status 5; the servers (``serve``, ``sim ur``) must answer, then stop on Ctrl-C;
``make`` lines name the Makefile's targets; the hardware test lines name test files
that read the variables they set. ``motioncal`` commands run in this process
(``service.cli.main``, the ``motioncal`` entry point), the servers as processes.
"""

from __future__ import annotations

import os
import re
import shlex
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest

from service.cli import main
from service.commands.common import EXIT_DEVICE
from sim_backend.ur_emulator import EmulatorProcess
from sim_backend.ur_emulator.process import pick_loopback_host

ROOT = Path(__file__).resolve().parent.parent
README = ROOT / "README.md"
UNSERVED_HOST = "192.168.1.10"
EMULATOR_HOST = "127.0.0.2"
RTDE_PORT = 30004
SERVER_START_S = 60.0
"""How long a server may take to answer (imports and start-up under load)."""


def readme_commands() -> list[str]:
    """The README's ``sh`` lines, comments removed, in order."""
    blocks = re.findall(r"```sh\n(.*?)```", README.read_text(encoding="utf-8"), re.S)
    lines = [line.strip() for block in blocks for line in block.splitlines()]
    return [line for line in lines if shlex.split(line, comments=True)]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_for(host: str, port: int, proc: subprocess.Popen) -> None:
    deadline = time.monotonic() + SERVER_START_S
    while time.monotonic() < deadline:
        assert proc.poll() is None, proc.communicate()
        try:
            with socket.create_connection((host, port), timeout=0.5):
                return
        except OSError:
            time.sleep(0.2)
    raise AssertionError(f"nothing answered on {host}:{port}")


def stop(proc: subprocess.Popen) -> None:
    """Ctrl-C, as the operator stops a foreground server."""
    proc.send_signal(signal.SIGINT)
    try:
        proc.wait(timeout=30)
    except subprocess.TimeoutExpired:
        proc.kill()
        raise


class Cell:
    """What the commands made so far, and how a README line is run."""

    def __init__(self, tmp: Path, ur_host: str, capfd: pytest.CaptureFixture[str]) -> None:
        self.tmp, self.ur_host, self.capfd = tmp, ur_host, capfd
        self.names: dict[str, str] = {
            "DIR": str(tmp / "report"),
            "IMPORTED.json": str(tmp / "imported.json"),
        }
        self.timings: list[tuple[float, str]] = []

    def argv(self, line: str) -> list[str]:
        words = shlex.split(line, comments=True)
        out = []
        for word in words:
            for name, value in self.names.items():
                word = re.sub(rf"(?<![\w/.]){re.escape(name)}(?![\w.])", value, word)
            out.append(word.replace(UNSERVED_HOST, self.ur_host))
        return out

    def run(self, line: str) -> None:
        started = time.monotonic()
        self._run(line)
        self.timings.append((time.monotonic() - started, line))

    def _run(self, line: str) -> None:
        words = self.argv(line)
        env = [w for w in words if re.fullmatch(r"[A-Z_]+=.*", w)]
        program, args = words[len(env)], words[len(env) + 1 :]
        if program == "make":
            self.make(args)
        elif program.endswith("/pytest"):
            self.hardware_test(env, args)
        else:
            assert program == ".venv/bin/motioncal", line
            if args[0] in ("serve", "sim"):
                self.server(args)
            else:
                self.command(line, args)

    def make(self, targets: list[str]) -> None:
        makefile = (ROOT / "Makefile").read_text(encoding="utf-8")
        for target in targets:
            assert re.search(rf"^{target}:", makefile, re.M), f"make {target}: no such target"

    def hardware_test(self, env: list[str], args: list[str]) -> None:
        text = (ROOT / args[0]).read_text(encoding="utf-8")
        for assignment in env:
            name, value = assignment.split("=", 1)
            assert name in text, f"{args[0]} does not read {name}"
            if name == "MOTIONCAL_HARDWARE":
                assert f'!= "{value}"' in text, f"{args[0]} is not asked for by {assignment}"

    def command(self, line: str, args: list[str]) -> None:
        status = main(args)
        out, err = self.capfd.readouterr()
        if "oak://" in args:  # no OAK here: one line naming it
            lines = [x for x in err.splitlines() if x.strip()]
            assert status == EXIT_DEVICE and len(lines) == 1, (line, err)
            assert lines[0].startswith("motioncal: camera oak://:") and "Traceback" not in err
            return
        assert status == 0, (line, out, err)
        job = re.search(r"^job directory  (.+)$", out, re.M)
        if job and "JOBDIR" not in self.names:
            job_dir = Path(job[1])
            assert job_dir.parent == self.tmp / "data" / "jobs"  # under the data directory
            self.names.update(
                JOBDIR=str(job_dir),
                **{"OBS.json": str(job_dir / "observations.json")},
                **{"RESULT.json": str(job_dir / "result.json")},
            )
        if "--json" in args and args[0] == "plan":
            (self.tmp / "poses.json").write_text(out)
            self.names["POSES.json"] = str(self.tmp / "poses.json")

    def server(self, args: list[str]) -> None:
        if args[0] == "sim":
            host = pick_loopback_host()
            args = [host if a == EMULATOR_HOST else a for a in args]
            port = RTDE_PORT
        else:
            host, port = "127.0.0.1", int(os.environ["MOTIONCAL_PORT"])
        cmd = [sys.executable, "-m", "service.cli", *args]
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            wait_for(host, port, proc)
            if args[0] == "serve":
                with urllib.request.urlopen(f"http://{host}:{port}/healthz", timeout=10) as r:
                    assert r.status == 200
        finally:
            stop(proc)
        _, err = proc.communicate()
        assert "Traceback" not in err, err


def test_every_readme_command_runs_as_written(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capfd: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.chdir(ROOT)
    monkeypatch.delenv("MOTIONCAL_CONFIG", raising=False)
    monkeypatch.setenv("MOTIONCAL_DATA_DIR", str(tmp_path / "data"))
    monkeypatch.setenv("MOTIONCAL_PORT", str(free_port()))
    monkeypatch.setenv("MOTIONCAL_TOKEN", "readme-test-token-0123456789")
    commands = readme_commands()
    for shown in (  # issues 16 and 17: each in one command
        "export RESULT.json --format opencv", "--mount fixed", "review JOBDIR",
        "solve OBS.json --exclude-views", "import easy-handeye", "import folder",
    ):  # fmt: skip
        assert any(shown in c for c in commands), shown
    with EmulatorProcess() as emulator:
        cell = Cell(tmp_path, emulator.host, capfd)
        for line in commands:
            cell.run(line)
    for seconds, line in cell.timings:  # shown with -s: where the time goes
        print(f"{seconds:6.1f} s  {line}")
    assert {"JOBDIR", "OBS.json", "RESULT.json", "POSES.json"} <= set(cell.names)
