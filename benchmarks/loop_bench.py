"""Closed-loop latency budget and soak of the running system (issue 8, items 1 and 5).

Loop under test (every node its own process, real Fast DDS, isolated domain):

    emg_publisher --/emg/raw--> stiffness_estimator --/stiffness/joint--> impedance_bridge (mode tele)
        --/robot/limb/left/joint_command--> fake_baxter          (+ bag_recorder in --soak)

Latency of one sEMG chunk: from the chunk's publication (middleware source timestamp of the
/emg/raw sample) to the reception of the first torque command computed from the stiffness that
chunk produced (middleware reception timestamp at a subscriber of the command topic, i.e. where
fake_baxter receives it). The bridge runs with ``command_stamp:=input`` so each command carries
the stamp of the stiffness sample it used, and the estimator stamps that sample with the
chunk's last-sample time, which ties the command to its chunk. Stages reported:
chunk -> stiffness published, stiffness -> command published, command -> received (medians,
and under ``latency_ms.stages`` each stage's p50 / p90 / p99 / max; ``latency_ms.tail``: each
stage's mean over the chunks at or above the end-to-end p99, i.e. where the tail goes); each
node's CPU (% of one core over the measured span; the probe's own too: it shares the cores) and
the estimator's own processing time per chunk (its status). Beside the stages, as a diagnostic,
``chunk_to_probe``: the chunk's delivery to the probe (source -> reception here).

The probe (:class:`Probe`): its subscriptions are on a hidden node that no executor spins; every
5 ms it takes what has arrived as CDR bytes with the message info and reads the stamps and the
command's effort in place. Every timestamp of the measurement is the middleware's (the writer's
``source_timestamp``, the ``received_timestamp`` when a sample reached this process's reader),
so taking the samples in batches leaves the figures' definition as it was with the executor's
callbacks, at a fifth of the probe's CPU (session 10: 10-11 % of a core against 47-50 % with
a SingleThreadedExecutor's callbacks; on two cores that load was part of what it measured:
benchmarks/REALTIME_RESULTS.md). The command (1 kHz) and joint-state streams are kept reliable
keep-last 100 (the commands' was depth 1): ``probe_samples`` counts per stream what was taken
and what was lost (gaps in the publisher's sequence numbers; zero in every undisturbed run).
Every matched chunk's timestamps are saved as ``<out>/latency_samples.npy`` (ns; columns chunk
pub, K pub, command pub, command recv, chunk recv here).

Soak: the same loop plus bag_recorder for --soak seconds at real time: RSS of every node
sampled every 10 s (slope by least squares over the second half, MB per 10 min), command and
chunk rates per minute, and the recorder's message counts against what a reliable probe
received.

Run:  .venv/bin/python benchmarks/loop_bench.py --latency 300          (5 min)
      .venv/bin/python benchmarks/loop_bench.py --soak 1800 --out /tmp/soak
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import struct
import time
from pathlib import Path

import numpy as np

from host_info import cpu_model

from dmp_impedance.experiment.supervisor import Supervisor
from dmp_impedance.testing.probe import ProbeNode
from dmp_impedance.testing.processes import executable
from dmp_impedance.testing.ros_env import isolated_env

_STAMP = struct.Struct("<iI")   # header.stamp right after the 4-byte CDR encapsulation
LEFT = ["left_s0", "left_s1", "left_e0", "left_e1", "left_w0", "left_w1", "left_w2"]


def rss_mb(pid: int) -> float:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return float("nan")


def cpu_s(pid: int) -> float:
    """User + system CPU time of process ``pid`` so far [s] (NaN once it is gone)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return float("nan")


def machine() -> str:
    return f"{cpu_model()}, {os.cpu_count()} cores, {platform.python_version()}, {platform.platform()}"


#: how often the probe takes what has arrived [s] (its subscriptions are polled, see :class:`Probe`)
POLL_PERIOD_S = 0.005
#: keep-last depth of the probe's 1 kHz subscriptions: 100 ms of samples, 20 poll periods
POLL_DEPTH = 100


class Probe(ProbeNode):
    """The shared probe node: source/receive timestamps of the loop's stages, taken in batches.

    The timestamps are the middleware's (``source_timestamp`` of the writer,
    ``received_timestamp`` when the sample reached this process's reader), so when Python takes a
    sample does not change them. The subscriptions therefore live on a hidden node that no executor
    spins, and :meth:`poll` takes everything queued every :data:`POLL_PERIOD_S` (as CDR bytes with
    the message info, :func:`~dmp_impedance.nodes.raw_take.take_serialized`): no executor wake-up
    and no callback per message on this 2-core machine, whose load is what is measured. The
    1 kHz streams are kept reliable, keep-last :data:`POLL_DEPTH` (compatible with their reliable
    publishers; the command stream's depth was 1 with the executor), and every take's
    ``publication_sequence_number`` is checked for gaps (:attr:`lost`: samples the probe missed).
    """

    def __init__(self, domain: int, fs: float, chunk: int) -> None:
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
        from rclpy.serialization import deserialize_message
        from sensor_msgs.msg import Image, JointState
        from trajectory_msgs.msg import JointTrajectory

        from diagnostic_msgs.msg import DiagnosticStatus

        from dmp_impedance.nodes.qos import LATCHED_QOS, STREAM_QOS
        from dmp_impedance.wire.cdr import JointStateReader

        super().__init__("loop_probe", domain)   # its own executor is never spun during a run
        self.deser = deserialize_message
        # the stamps and the command's effort are read off the CDR bytes in place (rclpy's
        # deserializer only for anything else): the probe's own CPU is load on the machine measured
        self.cmd_reader = JointStateReader()
        self.js_reader = JointStateReader()
        self.Image, self.JointState, self.JointTrajectory = Image, JointState, JointTrajectory
        self.DiagnosticStatus = DiagnosticStatus
        self.lag_ns = int(round((chunk - 1) / fs * 1e9))    # stiffness stamp = chunk stamp + this
        self.chunk_pub: dict[int, tuple[int, int]] = {}      # chunk stamp [ns] -> source ts, received here
        self.k_pub: dict[int, int] = {}                      # stiffness stamp -> source ts
        self.seen_cmd: set[int] = set()
        #: chunk pub, k pub, cmd pub, cmd recv [ns] (the measurement), chunk recv here (a diagnostic)
        self.samples: list[tuple[int, int, int, int, int]] = []
        self.unmatched = 0
        self.n_chunks = self.n_cmds = 0
        self.per_minute: dict[int, list[int]] = {}
        self.t0 = time.monotonic()
        self.q = None
        fast_qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=POLL_DEPTH,
                              reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
        import rclpy
        self.input_node = rclpy.create_node("_loop_probe_input", context=self.context,
                                            start_parameter_services=False, enable_rosout=False)
        sub = self.input_node.create_subscription

        def never(*_a: object) -> None:     # no executor spins the hidden node
            return None

        #: (subscription, handler, topic) in the order each poll takes them: the chunk and the
        #: stiffness before the commands that may match them
        self.sources = [(sub(Image, "/emg/raw", never, STREAM_QOS, raw=True), self._on_chunk, "/emg/raw"),
                        (sub(JointState, "/stiffness/joint", never, STREAM_QOS, raw=True), self._on_k,
                         "/stiffness/joint"),
                        (sub(JointState, "/robot/limb/left/joint_command", never, fast_qos, raw=True), self._on_cmd,
                         "/robot/limb/left/joint_command"),
                        (sub(JointState, "/robot/joint_states", never, fast_qos, raw=True), self._on_state,
                         "/robot/joint_states"),
                        (sub(DiagnosticStatus, "/stiffness/status", never, LATCHED_QOS, raw=True),
                         self._on_est_status, "/stiffness/status")]
        #: per topic: samples taken, and per stream samples missed (gaps in the publisher's
        #: sequence numbers; not the latched status: depth 1, only its newest matters)
        self.taken = {t: 0 for _s, _h, t in self.sources}
        self.lost = {t: 0 for _s, _h, t in self.sources if t != "/stiffness/status"}
        self._last_seq: dict[str, int] = {}
        self.est_status: dict[str, str] = {}
        self.sp = self.node.create_publisher(JointTrajectory, "/dmp/setpoint", STREAM_QOS)

    @staticmethod
    def _ns(stamp) -> int:
        return stamp.sec * 1_000_000_000 + stamp.nanosec

    def _stamp(self, data: bytes, cls) -> int:
        """header.stamp [ns] of a message's CDR bytes (plain little-endian: read in place)."""
        if data[:2] == b"\x00\x01" and len(data) >= 12:
            sec, nsec = _STAMP.unpack_from(data, 4)
            return sec * 1_000_000_000 + nsec
        return self._ns(self.deser(data, cls).header.stamp)

    def _minute(self, key: int) -> None:
        m = int((time.monotonic() - self.t0) // 60)
        self.per_minute.setdefault(m, [0, 0])[key] += 1

    def poll(self) -> int:
        """Take and handle every sample queued on each subscription (oldest first, topic by topic
        in :attr:`sources` order); count them and the gaps in their sequence numbers. Returns how
        many were taken."""
        n = 0
        last_seq, lost = self._last_seq, self.lost
        for sub, handler, topic in self.sources:
            counted = topic in lost
            handle, msg_type = sub.handle, sub.msg_type
            k = 0
            with handle:
                while (got := handle.take_message(msg_type, True)) is not None:
                    data, info = got
                    if counted:
                        seq = info["publication_sequence_number"]
                        prev = last_seq.get(topic)
                        if prev is not None and seq > prev + 1:
                            lost[topic] += seq - prev - 1
                        last_seq[topic] = seq
                    handler(data, info)
                    k += 1
            self.taken[topic] += k
            n += k
        return n

    def _on_chunk(self, data: bytes, info: dict) -> None:
        self.chunk_pub[self._stamp(data, self.Image)] = (info["source_timestamp"], info["received_timestamp"])
        self.n_chunks += 1
        self._minute(0)

    def _on_k(self, data: bytes, info: dict) -> None:
        self.k_pub[self._stamp(data, self.JointState)] = info["source_timestamp"]

    def _on_cmd(self, data: bytes, info: dict) -> None:
        got = self.cmd_reader.read(data)
        effort = got[3] if got is not None else self.deser(data, self.JointState).effort
        if not len(effort):
            return
        self.n_cmds += 1
        self._minute(1)
        st = self._stamp(data, self.JointState)
        if st in self.seen_cmd:
            return
        self.seen_cmd.add(st)
        chunk = self.chunk_pub.pop(self._match(st - self.lag_ns), None)
        kp = self.k_pub.pop(st, None)
        if chunk is None or kp is None:
            self.unmatched += 1
            return
        self.samples.append((chunk[0], kp, info["source_timestamp"], info["received_timestamp"], chunk[1]))

    def _match(self, key: int) -> int:
        if key in self.chunk_pub:
            return key
        for k in self.chunk_pub:           # rounding of the stamp arithmetic (< 1 us)
            if abs(k - key) < 1000:
                return k
        return key

    def _on_est_status(self, data: bytes, _info: dict) -> None:
        msg = self.deser(data, self.DiagnosticStatus)
        self.est_status = {v.key: v.value for v in msg.values}

    def _on_state(self, data: bytes, _info: dict) -> None:
        if self.q is not None:          # only the first joint state is used (the held setpoint)
            return
        msg = self.deser(data, self.JointState)
        names = list(msg.name)
        self.q = [msg.position[names.index(j)] for j in LEFT]

    def publish_setpoint(self) -> None:
        if self.q is None:
            return
        from std_msgs.msg import Header
        from trajectory_msgs.msg import JointTrajectoryPoint

        if not hasattr(self, "q_hold"):
            self.q_hold = list(self.q)
        self.sp.publish(self.JointTrajectory(header=Header(stamp=self.node.get_clock().now().to_msg()),
                                             joint_names=LEFT,
                                             points=[JointTrajectoryPoint(positions=self.q_hold,
                                                                          velocities=[0.0] * 7)]))

    def spin_for(self, seconds: float, every=None, period: float = 0.02) -> None:
        """For ``seconds``: :meth:`poll` every :data:`POLL_PERIOD_S` (absolute deadlines) and call
        ``every`` every ``period`` s."""
        now = time.monotonic()
        end = now + seconds
        nxt = now
        nxt_poll = now
        while True:
            self.poll()
            now = time.monotonic()
            if every is not None and now >= nxt:
                nxt += period
                every()
            if now >= end:
                return
            nxt_poll += POLL_PERIOD_S
            if nxt_poll > now:
                time.sleep(min(nxt_poll, end) - now)
            else:
                nxt_poll = now

    def close(self) -> None:
        self.input_node.destroy_node()
        super().close()


#: (name, column from, column to) of the latency samples (chunk pub, k pub, cmd pub, cmd recv)
STAGES = (("chunk_to_stiffness", 0, 1), ("stiffness_to_command", 1, 2), ("command_transport", 2, 3),
          ("end_to_end", 0, 3))
#: a diagnostic beside them (not part of the latency): the chunk's delivery to the probe, a
#: normal-priority reader of /emg/raw like the estimator's (its FIFO receive thread aside)
CHUNK_TO_PROBE = ("chunk_to_probe", 0, 4)


def stage_stats(ms: np.ndarray) -> dict[str, float]:
    """p50 / p90 / p99 / max of one stage's latencies [ms]."""
    return {"p50": float(np.percentile(ms, 50)), "p90": float(np.percentile(ms, 90)),
            "p99": float(np.percentile(ms, 99)), "max": float(ms.max())}


def tail_stages(s: np.ndarray, q: float = 99.0) -> dict[str, float]:
    """Where the tail goes: over the chunks whose end-to-end latency is at or above its ``q``-th
    percentile, the mean of each stage [ms] (they add up to the tail's mean end to end) and how
    many chunks that is."""
    total = s[:, 3] - s[:, 0]
    tail = s[total >= np.percentile(total, q)]
    out = {name: float(np.mean(tail[:, b] - tail[:, a]) / 1e6) for name, a, b in STAGES + (CHUNK_TO_PROBE,)}
    out["n"] = int(len(tail))
    return out


def run(args: argparse.Namespace) -> dict:
    domain = 150 + os.getpid() % 40
    env = isolated_env(domain)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    duration = args.soak or args.latency
    result: dict = {"date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), "machine": machine(),
                    "duration_s": duration, "mode": "soak" if args.soak else "latency"}
    probe = Probe(domain, 2000.0, 20)
    with Supervisor(out / "logs", env) as sup:
        if args.soak:
            sup.start("bag_recorder", [executable("bag_recorder"), "--ros-args", "-p", f"output:={out / 'soak_bag'}",
                                       "-p", "topics:=['/emg/raw', '/stiffness/joint', '/robot/joint_states', "
                                       "'/robot/limb/left/joint_command']", "-p", "overwrite:=true"])
        sup.start("fake_baxter", [executable("fake_baxter")])
        sup.start("stiffness_estimator", [executable("stiffness_estimator")])
        sup.start("impedance_bridge", [executable("impedance_bridge"), "--ros-args", "-p", "mode:=tele",
                                       "-p", "command_stamp:=input"])
        probe.spin_for(4.0, probe.publish_setpoint)
        emg = sup.start("emg_publisher", [executable("emg_publisher"), "--ros-args",
                                          "-p", "profile_times:=[0.0, 2.0, 4.0, 6.0]",
                                          "-p", "profile_levels:=[0.2, 0.8, 0.8, 0.2]"])
        probe.spin_for(3.0, probe.publish_setpoint)     # warm-up (envelope filters, discovery)
        probe.samples.clear()
        probe.unmatched = 0
        probe.taken = dict.fromkeys(probe.taken, 0)
        probe.lost = dict.fromkeys(probe.lost, 0)
        probe.t0 = time.monotonic()
        probe.per_minute.clear()
        pids = {c.name: c.proc.pid for c in sup.children}
        rss: dict[str, list[tuple[float, float]]] = {n: [] for n in pids}
        cpu0 = {n: cpu_s(pid) for n, pid in pids.items()}
        cpu0["probe (this process)"] = cpu_s(os.getpid())
        t_start = time.monotonic()
        next_rss = t_start
        while time.monotonic() - t_start < duration:
            probe.spin_for(1.0, probe.publish_setpoint)
            sup.check()
            if time.monotonic() >= next_rss:
                next_rss += 10.0
                for n, pid in pids.items():
                    rss[n].append((time.monotonic() - t_start, rss_mb(pid)))
        span = time.monotonic() - t_start
        cpu = {n: (cpu_s(pid) - cpu0[n]) / span * 100.0 for n, pid in pids.items()}
        cpu["probe (this process)"] = (cpu_s(os.getpid()) - cpu0["probe (this process)"]) / span * 100.0
        est_status = dict(probe.est_status)
        # what the probe took over the measured span and missed (sequence-number gaps)
        result["probe_samples"] = {"taken": dict(probe.taken), "lost": dict(probe.lost)}
        counts_probe = {"/emg/raw": probe.n_chunks}
        sup.stop(emg)
        probe.spin_for(1.0, probe.publish_setpoint)
        counts_probe["/emg/raw"] = probe.n_chunks
    probe.spin_for(0.2)
    probe.close()
    s = np.array(probe.samples, dtype=np.int64)
    # every matched chunk's timestamps [ns]: chunk pub, K pub, command pub, command recv, chunk recv here
    np.save(out / "latency_samples.npy", s)
    if len(s):
        total = (s[:, 3] - s[:, 0]) / 1e6
        result["latency_ms"] = {
            "n": int(len(s)), "unmatched": probe.unmatched,
            "end_to_end": {"p50": float(np.percentile(total, 50)), "p99": float(np.percentile(total, 99)),
                           "max": float(total.max())},
            "chunk_to_stiffness": float(np.median((s[:, 1] - s[:, 0]) / 1e6)),
            "stiffness_to_command": float(np.median((s[:, 2] - s[:, 1]) / 1e6)),
            "command_transport": float(np.median((s[:, 3] - s[:, 2]) / 1e6)),
            "stages": {name: stage_stats((s[:, b] - s[:, a]) / 1e6) for name, a, b in STAGES + (CHUNK_TO_PROBE,)},
            "tail": tail_stages(s),
        }
    minutes = sorted(probe.per_minute)
    result["rates_per_minute"] = {"chunks": [probe.per_minute[m][0] for m in minutes],
                                  "commands": [probe.per_minute[m][1] for m in minutes]}
    slopes = {}
    for n, series in rss.items():
        arr = np.array(series)
        if len(arr) >= 4:
            half = arr[len(arr) // 2:]
            slope = np.polyfit(half[:, 0], half[:, 1], 1)[0] * 600.0   # MB per 10 min
            slopes[n] = {"rss_start_mb": float(arr[0, 1]), "rss_end_mb": float(arr[-1, 1]),
                         "slope_mb_per_10min": float(slope)}
    result["rss"] = slopes
    result["cpu_percent_of_a_core"] = {n: round(v, 1) for n, v in cpu.items()}
    # the estimator's own figure (its status): chunk callback start -> outputs published [us],
    # over its last 2000 chunks
    result["estimator_proc_us"] = {k: est_status.get(f"proc_us_{k}") for k in ("p50", "p99", "max")}
    if args.soak:
        from dmp_impedance.bags.reader import bag_info

        info = bag_info(out / "soak_bag")
        rec = {t.name: t.message_count for t in info.topics}
        result["recorder"] = {"recorded_emg_chunks": rec.get("/emg/raw", 0),
                              "probe_emg_chunks": counts_probe["/emg/raw"],
                              **recorder_loss(out / "soak_bag", out / "logs" / "emg_publisher.log",
                                              chunk_period_ns=10_000_000)}
    return result


def recorder_loss(bag: Path, publisher_log: Path, chunk_period_ns: int) -> dict:
    """Loss of /emg/raw chunks in the bag against the publisher's own sequence.

    Chunk k of a run is stamped ``t0 + k * chunk_period`` (drift-free pacing), so the stamps in
    the bag give each recorded chunk's index. Chunks the publisher itself skipped after a stall
    are counted from its log ("skipped N chunk(s)"); whatever else is missing between the first
    and the last recorded chunk was published but not recorded."""
    import re
    import struct

    from dmp_impedance.bags.reader import read_messages

    stamps = []
    for _topic, _type, _log, data in read_messages(bag, ["/emg/raw"]):
        sec, nsec = struct.unpack_from("<iI", data, 4)   # CDR: 4-byte header, then header.stamp
        stamps.append(sec * 1_000_000_000 + nsec)
    if not stamps:
        return {"chunk_index_span": 0, "publisher_skipped": 0, "lost_in_recorder": None}
    st = np.array(stamps, dtype=np.int64)
    idx = np.rint((st - st.min()) / chunk_period_ns).astype(np.int64)
    unique = np.unique(idx)
    span = int(unique[-1] - unique[0] + 1)
    text = publisher_log.read_text(errors="replace") if publisher_log.exists() else ""
    skipped = sum(int(n) for n in re.findall(r"skipped (\d+) chunk", text))
    return {"chunk_index_span": span, "unique_recorded": int(unique.size),
            "duplicates": int(idx.size - unique.size), "publisher_skipped": skipped,
            "lost_in_recorder": span - int(unique.size) - skipped}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--latency", type=float, default=300.0, help="latency run length [s] (300)")
    ap.add_argument("--soak", type=float, default=0.0, help="soak run length [s] (0 = latency run only)")
    ap.add_argument("--out", default="/tmp/loop_bench")
    ap.add_argument("--json", default="", help="also write the result here")
    args = ap.parse_args()
    res = run(args)
    text = json.dumps(res, indent=2)
    print(text)
    if args.json:
        Path(args.json).write_text(text)


if __name__ == "__main__":
    main()
