"""The package's executables as child processes, each with its own log file, and the load
publisher of the bag tests and benchmark."""
from __future__ import annotations

import contextlib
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


def open_files(pid: int) -> set[str]:
    """The paths of the files process ``pid`` holds open (its ``/proc/<pid>/fd`` links; empty
    when it has ended)."""
    fd_dir = Path(f"/proc/{pid}/fd")
    paths: set[str] = set()
    try:
        entries = list(fd_dir.iterdir())
    except OSError:
        return paths
    for fd in entries:
        try:
            paths.add(os.readlink(fd))
        except OSError:   # closed meanwhile
            continue
    return paths


#: how long a process that did not stop in time has to write its stacks after SIGABRT [s]
ABORT_GRACE_S = 3.0


def stop_process(proc: subprocess.Popen, sig: int = signal.SIGINT, timeout: float = 10.0) -> int:
    """Send ``sig`` to the process; if it is still running after ``timeout`` s, SIGABRT it (a node
    of the package enables :mod:`faulthandler`: its log then ends with every thread's Python stack,
    and its exit code is -6), then SIGKILL its process group; return the exit code."""
    if proc.poll() is None:
        proc.send_signal(sig)
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            if sig not in (signal.SIGKILL, signal.SIGABRT):
                proc.send_signal(signal.SIGABRT)
                with contextlib.suppress(subprocess.TimeoutExpired):
                    proc.wait(ABORT_GRACE_S)
            try:
                os.killpg(proc.pid, signal.SIGKILL)
            except ProcessLookupError:
                proc.kill()
            proc.wait(10)
    return proc.returncode


def stop_processes(procs: Mapping[str, subprocess.Popen], timeout: float = 15.0) -> tuple[dict[str, int], list[str]]:
    """SIGINT every running process of ``procs`` at once (they shut down in parallel), then wait
    up to ``timeout`` s for each in turn and SIGABRT (their stacks to their logs), then SIGKILL,
    those still running. Returns the exit codes by name and the names that had to be killed."""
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
            codes[name] = stop_process(p, signal.SIGABRT, ABORT_GRACE_S)   # its stacks, then SIGKILL
    return codes, killed


def load_publisher_command(*args: str) -> list[str]:
    """The command line of a :func:`publish_load` child process with ``args``."""
    return [sys.executable, "-c", "from dmp_impedance.testing.processes import publish_load; publish_load()",
            *args]


def publish_load(argv: list[str] | None = None) -> None:
    """A plain rclpy publisher, the load of the bag tests and of ``benchmarks/bag_bench.py`` (run
    it as a child process: :func:`load_publisher_command`).

    sensor_msgs/JointState (7 joints, position[0] = index) at ``--js-rate`` and EMG chunks
    (sensor_msgs/Image 64FC1, 20 samples x 4 channels, data = noise + index) at ``--emg-rate``
    (0: not published), RELIABLE KEEP_LAST(``--depth``), once every topic has a subscriber;
    messages due within ``--batch`` s (1 ms) of a wake-up go out together.
    Prints ``publishing`` when it starts, then one JSON line: ``counts`` per stream, ``acked``
    (every sample acknowledged within ``--ack-timeout`` s), ``elapsed`` (the loop's seconds) and
    ``max_late`` (its worst delay against the schedule, s); ``{"error": "no subscriber"}`` and
    exit code 3 when no subscriber came within 30 s.
    """
    import argparse
    import json
    import struct
    import time

    import numpy as np
    import rclpy
    from rclpy.duration import Duration
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import Image, JointState

    from dmp_impedance.wire.serialization import encode

    ap = argparse.ArgumentParser(description="load publisher of the bag tests and benchmark")
    ap.add_argument("--js-topic", default="/robot/joint_states")
    ap.add_argument("--emg-topic", default="/emg/raw")
    ap.add_argument("--js-rate", type=float, default=1000.0)
    ap.add_argument("--emg-rate", type=float, default=100.0)
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--depth", type=int, default=1000)
    ap.add_argument("--ack-timeout", type=float, default=20.0)
    ap.add_argument("--batch", type=float, default=0.001, help="publish what is due this far ahead [s]")
    a = ap.parse_args(argv)
    rclpy.init()
    node = rclpy.create_node("load_publisher")
    qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=a.depth,
                     reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
    pubs = {}
    if a.js_rate > 0:
        pubs["js"] = node.create_publisher(JointState, a.js_topic, qos)
    if a.emg_rate > 0:
        pubs["emg"] = node.create_publisher(Image, a.emg_topic, qos)
    deadline = time.monotonic() + 30.0
    while any(p.get_subscription_count() < 1 for p in pubs.values()):
        if time.monotonic() > deadline:
            print(json.dumps({"error": "no subscriber"}), flush=True)
            sys.exit(3)
        time.sleep(0.01)
    time.sleep(0.3)  # matched: let the reliable handshake complete
    print("publishing", flush=True)
    names = ["left_s0", "left_s1", "left_e0", "left_e1", "left_w0", "left_w1", "left_w2"]
    # Both streams go out as CDR bytes (one template each, stamp and value written in place) from
    # a loop that wakes once per ``--batch`` s and publishes everything due by then through the
    # publishers' handles (held once per wake-up): a fraction of the CPU of a conversion, a
    # sleep and rclpy's publish wrapper per message, so that the benchmark measures the
    # recorder and not its load (on 2 cores the load shares the recorder's CPU).
    sentinel = 1234567.890625
    js = JointState(name=names, position=[sentinel] + [0.1 * j for j in range(6)], velocity=[0.0] * 7,
                    effort=[0.0] * 7)
    js_cdr = bytearray(encode(js))
    pos0 = js_cdr.index(struct.pack("<d", sentinel))
    img = Image(height=20, width=4, encoding="64FC1", is_bigendian=0, step=32,
                data=np.full((20, 4), sentinel).tobytes())
    img.header.frame_id = "emg"
    emg_cdr = bytearray(encode(img))
    data0 = emg_cdr.index(struct.pack("<d", sentinel) * 80)
    stamp_pack = struct.Struct("<iI").pack_into   # header.stamp, right after the 4-byte encapsulation
    pos_pack = struct.Struct("<d").pack_into
    noise = np.random.default_rng(0).standard_normal((64, 20, 4))   # data = noise + index
    counts = {k: 0 for k in pubs}
    period = {"js": 1.0 / a.js_rate if a.js_rate > 0 else 0, "emg": 1.0 / a.emg_rate if a.emg_rate > 0 else 0}
    handles = {k: p.handle for k, p in pubs.items()}
    t0 = time.monotonic()
    end = t0 + a.duration
    late = 0.0
    total = {}   # messages of each stream: index i goes out while i * period < duration
    for k in pubs:
        n = max(int(a.duration / period[k]) - 1, 0)
        while n * period[k] < a.duration:
            n += 1
        total[k] = n
    while True:
        # the next message due, over the streams; sleep until then, then publish all due by
        # now + batch (in time order within each stream; streams are independent topics)
        nxt = {k: t0 + counts[k] * period[k] for k in pubs if counts[k] < total[k]}
        if not nxt:
            break
        t = min(nxt.values())
        now = time.monotonic()
        if t > now:
            time.sleep(t - now)
            now = time.monotonic()
        else:
            late = max(late, now - t)
        horizon = now + a.batch
        for k, t_k in nxt.items():
            due = min(total[k], int((min(horizon, end) - t0) / period[k]) + 1)
            first = counts[k]
            if due <= first:
                continue
            late = max(late, now - t_k)
            handle = handles[k]
            with handle:
                publish = handle.publish_raw
                if k == "js":
                    for i in range(first, due):
                        stamp_pack(js_cdr, 4, *divmod(time.time_ns(), 1_000_000_000))
                        pos_pack(js_cdr, pos0, float(i))
                        publish(bytes(js_cdr))
                else:
                    for i in range(first, due):
                        stamp_pack(emg_cdr, 4, *divmod(time.time_ns(), 1_000_000_000))
                        emg_cdr[data0:data0 + 640] = (noise[i % 64] + i).tobytes()
                        publish(bytes(emg_cdr))
            counts[k] = due
    elapsed = time.monotonic() - t0
    acked = all(p.wait_for_all_acked(Duration(seconds=a.ack_timeout)) for p in pubs.values())
    print(json.dumps({"counts": counts, "acked": acked, "elapsed": elapsed, "max_late": late}), flush=True)
    node.destroy_node()
    rclpy.shutdown()
