"""The demo's child supervision: an interrupt never leaves a started child untracked."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from dmp_impedance.experiment import supervisor as sv


@pytest.fixture(autouse=True)
def ctrl_c_raises_keyboard_interrupt():
    """Python's own SIGINT handler for the test (a test runner may have installed another)."""
    old = signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, old)


def test_interrupts_deferred_holds_sigint_until_the_block_ends() -> None:
    reached_end_of_block = False
    with pytest.raises(KeyboardInterrupt), sv.interrupts_deferred():
        os.kill(os.getpid(), signal.SIGINT)
        for _ in range(1000):   # many bytecode boundaries: a handler would have run here
            pass
        reached_end_of_block = True
    assert reached_end_of_block
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler   # restored


def test_a_ctrl_c_right_after_the_fork_still_registers_and_reaps_the_child(tmp_path: Path,
                                                                          monkeypatch: pytest.MonkeyPatch) -> None:
    real_popen = subprocess.Popen
    started: list[subprocess.Popen] = []

    def popen_then_interrupt(*args: object, **kwargs: object) -> subprocess.Popen:
        proc = real_popen(*args, **kwargs)   # type: ignore[call-overload]
        started.append(proc)
        os.kill(os.getpid(), signal.SIGINT)   # Ctrl-C between the fork and the registration
        return proc

    monkeypatch.setattr(sv.subprocess, "Popen", popen_then_interrupt)
    sup = sv.Supervisor(tmp_path)
    with pytest.raises(KeyboardInterrupt):
        sup.start("sleeper", [sys.executable, "-c", "import time; time.sleep(60)"])
    assert [c.proc for c in sup.children] == started
    codes = sup.stop_all(timeout=5.0)
    assert started[0].poll() is not None and codes["sleeper"] == started[0].returncode
    assert sup.children == []


def test_a_child_that_ignores_sigint_and_sigterm_is_aborted_with_its_stack_then_reaped(tmp_path: Path) -> None:
    """A child whose shutdown hangs gets SIGABRT after the SIGINT and SIGTERM graces: a process
    with faulthandler (the package's nodes) then leaves where it hung in its log."""
    script = ("import faulthandler, signal, sys, time\n"
              "faulthandler.enable()\n"
              "signal.signal(signal.SIGINT, signal.SIG_IGN)\n"
              "signal.signal(signal.SIGTERM, signal.SIG_IGN)\n"
              "def stuck_in_shutdown():\n"
              "    print('ready', flush=True)\n"
              "    time.sleep(120)\n"
              "stuck_in_shutdown()\n")
    sup = sv.Supervisor(tmp_path)
    child = sup.start("stuck", [sys.executable, "-c", script])
    deadline = time.monotonic() + 60.0   # its handlers are in place once it printed
    while "ready" not in child.log.read_text() and child.proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    assert "ready" in child.log.read_text(), child.log.read_text()
    assert sup.stop(child, timeout=0.5) == -signal.SIGABRT
    text = child.log.read_text()
    assert "Fatal Python error: Aborted" in text and "in stuck_in_shutdown" in text, text
