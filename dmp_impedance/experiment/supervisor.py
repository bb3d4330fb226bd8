"""Child-process supervision for multi-node runs (the demo's stand-in for ``ros2 launch``).

No ROS imports. Each node runs as its own process (its own session, so a terminal's Ctrl-C
reaches only the supervisor, which then stops the children in order). Logs go to one file per
child. A child that exits while it should be running raises :class:`ChildDied` with the tail of
its log; :meth:`Supervisor.stop_all` sends SIGINT (nodes finalise, e.g. the bag recorder closes
its bag), then SIGTERM, then SIGABRT (a node of the package, which enables :mod:`faulthandler`,
then writes every thread's Python stack to its log: where a shutdown hung), then SIGKILL, and
always reaps every child. It stops the children in two waves, each all at once (a node's
shutdown takes ~0.3 s, mostly waiting: one after another the demonstration's five took 1.2 s):
first every child, then those started with ``stop_last`` (the recorders: every publisher is gone
before a recorder closes its bag).

A Ctrl-C of the supervisor raises KeyboardInterrupt wherever the main thread is. Inside
:meth:`Supervisor.start` that could be after the fork and before the child is in the list, and
the child would outlive the supervisor; :func:`interrupts_deferred` holds the interrupt until
the child is registered.
"""
from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType
from typing import Iterator, Sequence


@contextlib.contextmanager
def interrupts_deferred(signals: Sequence[int] = (signal.SIGINT, signal.SIGTERM)) -> Iterator[None]:
    """Hold ``signals`` received inside the block and deliver them (to the handlers in place
    before it) when it ends. Only the main thread has signal handlers; elsewhere a no-op."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    pending: list[int] = []

    def hold(signum: int, _frame: FrameType | None) -> None:
        pending.append(signum)

    old = {s: signal.signal(s, hold) for s in signals}
    try:
        yield
    finally:
        for s, handler in old.items():
            signal.signal(s, handler)
        for s in dict.fromkeys(pending):
            signal.raise_signal(s)


class ChildDied(RuntimeError):
    """A supervised process exited unexpectedly; the message carries the end of its log."""


@dataclass
class Child:
    name: str
    proc: subprocess.Popen
    log: Path
    expect_exit: bool = False
    log_file: object = field(default=None, repr=False)
    #: stopped by :meth:`Supervisor.stop_all` after every other child (a recorder)
    stop_last: bool = False

    def tail(self, n_bytes: int = 3000) -> str:
        try:
            data = self.log.read_bytes()
        except OSError:
            return ""
        return data[-n_bytes:].decode(errors="replace")


class Supervisor:
    """Start, watch and stop named child processes with per-child log files."""

    def __init__(self, log_dir: Path, env: dict[str, str] | None = None) -> None:
        self.log_dir = Path(log_dir)
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.env = dict(os.environ if env is None else env)
        self.children: list[Child] = []

    def start(self, name: str, argv: Sequence[str], *, expect_exit: bool = False, stop_last: bool = False) -> Child:
        """Start ``argv`` as the child ``name`` (its log ``<log_dir>/<name>.log``); ``expect_exit``:
        it may end by itself; ``stop_last``: :meth:`stop_all` stops it after every other child."""
        log = self.log_dir / f"{name}.log"
        with interrupts_deferred():   # a started child is always in self.children
            fh = open(log, "ab")  # noqa: SIM115 - closed in _reap
            try:
                proc = subprocess.Popen(list(argv), stdout=fh, stderr=subprocess.STDOUT,
                                        stdin=subprocess.DEVNULL, env=self.env, start_new_session=True)
            except BaseException:
                fh.close()
                raise
            child = Child(name, proc, log, expect_exit, fh, stop_last)
            self.children.append(child)
        return child

    def check(self) -> None:
        """Raise :class:`ChildDied` if a child that should be running has exited."""
        for c in self.children:
            code = c.proc.poll()
            if code is not None and not c.expect_exit:
                raise ChildDied(f"{c.name} exited with code {code}; its log ({c.log}) ends with:\n{c.tail()}")

    def wait_exit(self, child: Child, timeout: float, poll: float = 0.1) -> int:
        """Wait for an expected exit of ``child`` while watching the others."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            code = child.proc.poll()
            if code is not None:
                if code != 0:
                    raise ChildDied(f"{child.name} failed with code {code}:\n{child.tail()}")
                return code
            self.check()
            time.sleep(poll)
        raise ChildDied(f"{child.name} did not finish within {timeout:.0f} s:\n{child.tail()}")

    #: the signals of a stop and how long each may take [s] (SIGINT's: the ``timeout`` argument)
    ESCALATION = ((signal.SIGINT, None), (signal.SIGTERM, 3.0), (signal.SIGABRT, 3.0), (signal.SIGKILL, 3.0))

    def stop(self, child: Child, timeout: float = 10.0) -> int:
        """SIGINT, then SIGTERM, then SIGABRT, then SIGKILL; returns the exit code (-6: it did not
        end within ``timeout`` + 3 s and its log ends with every thread's Python stack: the
        package's nodes enable :mod:`faulthandler`)."""
        return self._stop_together([child], timeout)[child.name]

    def _stop_together(self, children: Sequence[Child], timeout: float) -> dict[str, int]:
        """:meth:`stop` for all of ``children`` at once: each signal of the escalation goes to every
        one still running, which then all have the same time [s] to end."""
        for sig, wait in self.ESCALATION:
            running = [c for c in children if c.proc.poll() is None]
            if not running:
                break
            for c in running:
                with contextlib.suppress(ProcessLookupError):
                    c.proc.send_signal(sig)
            end = time.monotonic() + (timeout if wait is None else wait)
            for c in running:
                try:
                    c.proc.wait(timeout=max(0.0, end - time.monotonic()))
                except subprocess.TimeoutExpired:
                    continue
        codes = {}
        for c in children:
            codes[c.name] = c.proc.wait()
            self._reap(c)
        return codes

    def stop_all(self, timeout: float = 10.0) -> dict[str, int]:
        """Stop every child: all at once, except those started with ``stop_last`` (recorders),
        stopped together after the others have ended; returns each one's exit code."""
        codes: dict[str, int] = {}
        for wave in ([c for c in self.children if not c.stop_last], [c for c in self.children if c.stop_last]):
            if wave:
                codes.update(self._stop_together(wave, timeout))
        self.children.clear()
        return codes

    @staticmethod
    def _reap(child: Child) -> None:
        fh = child.log_file
        if fh is not None:
            fh.close()  # type: ignore[attr-defined]
            child.log_file = None

    def __enter__(self) -> "Supervisor":
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop_all()
