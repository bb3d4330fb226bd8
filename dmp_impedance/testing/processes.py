"""The package's executables as child processes, each with its own log file."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path
from typing import Mapping

VENV_BIN = Path(sys.executable).parent


def executable(name: str) -> str:
    """Path of one of the package's console scripts in the active environment."""
    path = VENV_BIN / name
    if not path.exists():
        raise FileNotFoundError(f"console script {name} not installed in {VENV_BIN}")
    return str(path)


def start_process(args: list[str], env: dict[str, str], log: Path) -> subprocess.Popen:
    """Start a node process in its own session with stdout+stderr to ``log`` (read it when a
    test fails)."""
    fh = open(log, "wb")  # noqa: SIM115 - the child's log, closed with the process by the caller
    return subprocess.Popen(args, env=env, stdout=fh, stderr=subprocess.STDOUT,
                            start_new_session=True)


def stop_process(proc: subprocess.Popen, sig: int = signal.SIGINT, timeout: float = 10.0) -> int:
    """Send ``sig`` to the process; SIGKILL its process group if it is still running after
    ``timeout`` s; return the exit code."""
    if proc.poll() is None:
        proc.send_signal(sig)
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            try:
                os.killpg(proc.pid, signal.SIGKILL)
            except ProcessLookupError:
                proc.kill()
            proc.wait(10)
    return proc.returncode


def stop_processes(procs: Mapping[str, subprocess.Popen], timeout: float = 15.0) -> tuple[dict[str, int], list[str]]:
    """SIGINT every running process of ``procs`` at once (they shut down in parallel), then wait
    up to ``timeout`` s for each in turn and SIGKILL those still running. Returns the exit codes
    by name and the names that had to be killed."""
    for p in procs.values():
        if p.poll() is None:
            p.send_signal(signal.SIGINT)
    codes: dict[str, int] = {}
    killed: list[str] = []
    for name, p in procs.items():
        try:
            codes[name] = p.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            killed.append(name)
            codes[name] = stop_process(p, signal.SIGKILL, timeout)
    return codes, killed
