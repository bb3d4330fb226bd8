"""Fault campaign across two network namespaces (run by benchmarks/fault_campaign.sh, as root).

Robot host (netns ``dmp_frobot``): fake_baxter, impedance_bridge and emg_publisher (the sEMG
amplifier's computer, so that the estimator's input crosses the link too). Learning host (netns
``dmp_flearn``, this process): stiffness_estimator, dmp_planner, bag_recorder and the monitor.
The bridge runs in ``mode: tele`` (setpoints from the planner, stiffness from the estimator): every
node is on the torque-command path and every input of the bridge crosses the veth.

Faults, one after the other on one running stack:
1. SIGKILL of each node during execution, then its restart: expected degradation, observed
   behaviour, bounded torque, time to recover.
2. Network on the veth (both directions): ``tc netem`` (tried; needs CONFIG_NET_SCH_NETEM),
   random loss with nftables (``numgen random``), outages (100 % drop), congestion delay with a
   ``tbf`` rate limit: bridge hold episodes, estimator states, age of the commands, torque.
3. Full disk: a recorder writing into a small tmpfs (real ENOSPC) next to a reference recorder.

Writes ``<out>/fault_results.json`` and prints the Markdown tables of benchmarks/FAULT_RESULTS.md.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np

from dmp_impedance.testing.faults import (
    LEFT,
    Monitor,
    Stack,
    log_stamps,
    make_model,
    restarted_recorder_argv,
    stack_argv,
)


HOLD = "setpoint/stiffness stale: holding position"
BACK = "tracking the plan again"
STALE_STATES = "joint states stale: not commanding"


class CampaignMonitor(Monitor):
    """Monitor with per-window statistics: torque bound, joint speed, command age, states seen."""

    def __init__(self, domain: int) -> None:
        super().__init__(domain)
        self.reset_window()

    def reset_window(self) -> None:
        self.w_cmd = 0
        self.w_t0 = time.monotonic()
        self.w_peak: tuple[float, int, float] = (0.0, -1, 0.0)   # (|tau|/limit, joint, s after reset)
        self.w_bad = self.n_cmd_bad
        self.w_tau = np.zeros(7)
        self.w_qd = 0.0
        self.w_age: list[float] = []
        self.w_est_states: dict[str, int] = {}
        self.w_modes: dict[str, int] = {}

    def _on_cmd(self, m: Any) -> None:
        super()._on_cmd(m)
        self.w_cmd += 1
        if len(m.effort) == 7:
            tau = np.abs(np.asarray(m.effort, dtype=float))
            if np.isfinite(tau).all():
                np.maximum(self.w_tau, tau, out=self.w_tau)
                ratio = tau / self.limit
                j = int(np.argmax(ratio))
                if ratio[j] > self.w_peak[0]:
                    self.w_peak = (float(ratio[j]), j, time.monotonic() - self.w_t0)
        stamp = m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec
        self.w_age.append(time.time() - stamp)

    def _on_state(self, m: Any) -> None:
        super()._on_state(m)
        self.w_qd = max(self.w_qd, float(np.max(np.abs(self.qd))))

    def _on_robot(self, m: Any) -> None:
        super()._on_robot(m)
        mode = self.robot.get("mode", "?")
        self.w_modes[mode] = self.w_modes.get(mode, 0) + 1

    def _on_estimator(self, m: Any) -> None:
        super()._on_estimator(m)
        st = self.estimator.get("state", "?")
        self.w_est_states[st] = self.w_est_states.get(st, 0) + 1

    def window(self) -> dict[str, Any]:
        from dmp_impedance.robot.baxter import EFFORT_LIMIT

        age = np.asarray(self.w_age) * 1e3
        return {
            "commands": self.w_cmd, "bad_commands": self.n_cmd_bad - self.w_bad,
            "max_tau_over_limit": round(float(np.max(self.w_tau / EFFORT_LIMIT)), 3),
            "bounded": bool(self.n_cmd_bad == self.w_bad and np.all(self.w_tau <= EFFORT_LIMIT * (1 + 1e-9))),
            "max_abs_qd": round(self.w_qd, 3),
            "peak": {"ratio": round(self.w_peak[0], 3), "joint": LEFT[self.w_peak[1]] if self.w_peak[1] >= 0 else "",
                     "t_s": round(self.w_peak[2], 2)},
            "cmd_age_ms": ({"p50": round(float(np.percentile(age, 50)), 1),
                            "p99": round(float(np.percentile(age, 99)), 1),
                            "max": round(float(age.max()), 1)} if len(age) else None),
            "estimator_states": dict(self.w_est_states), "robot_modes": dict(self.w_modes),
        }


def sh(cmd: list[str], check: bool = False) -> subprocess.CompletedProcess:
    r = subprocess.run(cmd, capture_output=True, text=True)
    if check and r.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)}: {r.stderr.strip()}")
    return r


# =========================================================================== network faults
class Link:
    """Fault injection on the veth pair, both directions (egress of each end)."""

    def __init__(self, ends: list[tuple[str, str]]) -> None:
        self.ends = ends  # (netns, device)

    def _ns(self, ns: str, *cmd: str) -> subprocess.CompletedProcess:
        return sh(["ip", "netns", "exec", ns, *cmd])

    def try_netem(self) -> str:
        ns, dev = self.ends[0]
        r = self._ns(ns, "tc", "qdisc", "add", "dev", dev, "root", "netem", "delay", "20ms", "loss", "5%")
        if r.returncode == 0:
            self._ns(ns, "tc", "qdisc", "del", "dev", dev, "root")
            return "available"
        return f"unavailable: `tc qdisc add dev {dev} root netem delay 20ms loss 5%` -> {r.stderr.strip()}"

    def loss(self, percent: int) -> None:
        for ns, dev in self.ends:
            rules = (f"table inet dmpfault {{\n chain out {{\n  type filter hook output priority 0;\n"
                     f"  oifname \"{dev}\" meta l4proto udp "
                     f"{f'numgen random mod 100 < {percent} ' if percent < 100 else ''}drop\n }}\n}}\n")
            r = subprocess.run(["ip", "netns", "exec", ns, "nft", "-f", "-"], input=rules, capture_output=True,
                               text=True)
            if r.returncode != 0:
                raise RuntimeError(f"nft in {ns}: {r.stderr.strip()}")

    def rate(self, rate: str, latency: str) -> None:
        for ns, dev in self.ends:
            r = self._ns(ns, "tc", "qdisc", "add", "dev", dev, "root", "tbf", "rate", rate, "burst", "16kb",
                         "latency", latency)
            if r.returncode != 0:
                raise RuntimeError(f"tbf in {ns}: {r.stderr.strip()}")

    def clear(self) -> None:
        for ns, dev in self.ends:
            self._ns(ns, "nft", "delete", "table", "inet", "dmpfault")
            self._ns(ns, "tc", "qdisc", "del", "dev", dev, "root")


# =========================================================================== campaign
class Campaign:
    def __init__(self, out: Path, robot_ns: str, link: Link, full_dir: Path | None) -> None:
        self.out = out
        self.link = link
        self.full_dir = full_dir
        self.results: dict[str, Any] = {"kills": [], "network": [], "full_disk": None}
        domain = int(os.environ.get("ROS_DOMAIN_ID", "143"))
        self.env = dict(os.environ, PYTHONUNBUFFERED="1")
        model = make_model(out / "model.yaml")
        argv = stack_argv(model, out, bridge_mode="tele", tau=20.0)
        prefix = ["ip", "netns", "exec", robot_ns]
        self.stack = Stack(self.env, out, argv, {n: prefix for n in ("fake_baxter", "impedance_bridge",
                                                                     "emg_publisher")})
        self.domain = domain
        self.mon: CampaignMonitor | None = None

    # -- helpers
    def bridge_log(self) -> str:
        return self.stack.log_text("impedance_bridge")

    def spin(self, s: float, until: Callable[[], bool] | None = None) -> bool:
        assert self.mon is not None
        return self.mon.spin(s, until)

    def healthy(self, timeout: float = 60.0) -> bool:
        m = self.mon
        n = m.n_cmd
        return self.spin(timeout, lambda: m.robot.get("mode") == "torque" and m.n_cmd > n + 300
                         and m.estimator.get("state") == "OK" and m.plan_status in ("RUNNING", "DONE"))

    def up(self) -> None:
        for name in ("fake_baxter", "impedance_bridge", "stiffness_estimator", "dmp_planner", "bag_recorder",
                     "emg_publisher"):
            self.stack.start(name)
        self.mon = CampaignMonitor(self.domain)
        m = self.mon
        if not self.spin(120.0, lambda: m.n_states > 20 and m.estimator.get("state") == "OK"
                         and m.plan_status == "IDLE"):
            raise RuntimeError(f"stack did not come up: {m.estimator}, plan {m.plan_status}, states {m.n_states}")
        m.start_plan(60.0)
        if not self.healthy():
            raise RuntimeError("no torque-mode execution")

    # -- 1. node kills
    def holding(self) -> bool:
        """The bridge's last hold/resume log line is a hold (it is holding now)."""
        log = self.bridge_log()
        return log.rfind(HOLD) > log.rfind(BACK)

    def kill(self, name: str, expected: str, degraded: Callable[[], bool], recovered: Callable[[], bool],
             after_restart: Callable[[], None] | None = None, still: Callable[[], bool] | None = None) -> None:
        m = self.mon
        self.stack.kill(name)
        t_kill = time.monotonic()
        m.reset_window()
        ok_degraded = self.spin(15.0, degraded)
        t_degraded = time.monotonic() - t_kill
        self.spin(2.0)   # stay degraded a while
        ok_degraded = ok_degraded and (still is None or still())   # still degraded after 2 s
        w = m.window()
        t_restart = time.monotonic()
        self.r0 = {"states": m.n_states, "cmd": m.n_cmd, "k": m.n_k}
        self.stack.start(name)
        if after_restart is not None:
            after_restart()
        ok_rec = self.spin(120.0, recovered)
        t_rec = time.monotonic() - t_restart
        healthy = self.healthy()
        row = {"node": name, "expected": expected, "degraded_as_expected": ok_degraded,
               "time_to_degraded_s": round(t_degraded, 2), "recovered": bool(ok_rec and healthy),
               "time_to_recover_s": round(t_rec, 1), **w}
        print(f"[faults] kill {name}: degraded {ok_degraded} ({t_degraded:.2f} s), recovered {ok_rec} "
              f"({t_rec:.1f} s), bounded {w['bounded']}, max |tau|/limit {w['max_tau_over_limit']}", flush=True)
        self.results["kills"].append(row)

    def kills(self) -> None:
        m, st = self.mon, self.stack
        from dmp_impedance.robot.stiffness_map import load_mapping

        k_safe = load_mapping(None).k_safe
        restart_plan = lambda: (self.spin(120.0, lambda: m.plan_status == "IDLE"), m.start_plan(60.0))  # noqa: E731

        n_hold = self.bridge_log().count(HOLD)
        self.kill("dmp_planner", "bridge holds the measured position with k_safe (setpoint stale > 0.1 s), "
                  "keeps commanding; restart + ~/start resumes tracking",
                  lambda: self.bridge_log().count(HOLD) > n_hold,
                  lambda: m.plan_status == "RUNNING", after_restart=restart_plan, still=self.holding)
        n_hold = self.bridge_log().count(HOLD)
        self.kill("stiffness_estimator", "bridge holds with k_safe (stiffness stale > 0.1 s); restart -> OK, "
                  "tracking again",
                  lambda: self.bridge_log().count(HOLD) > n_hold,
                  lambda: "estimating from" in st.log_text("stiffness_estimator", all_starts=False)
                  and m.estimator.get("state") == "OK", still=self.holding)
        self.kill("emg_publisher", "estimator STALE, K ramps to k_safe and is still published; bridge keeps "
                  "tracking with it; restart -> gap reset, WARMUP, OK",
                  lambda: m.estimator.get("state") == "STALE" and np.allclose(m.k, k_safe, rtol=0.02, atol=0.05),
                  lambda: m.estimator.get("state") == "OK")
        timeouts = int(m.robot.get("command_timeouts", 0))
        self.kill("impedance_bridge", "fake_baxter falls back to position hold after its 0.2 s command "
                  "timeout; restart -> torque mode",
                  lambda: m.robot.get("mode") == "position" and int(m.robot.get("command_timeouts", 0)) > timeouts,
                  lambda: m.robot.get("mode") == "torque" and m.n_cmd > self.r0["cmd"] + 300)
        n_stale = self.bridge_log().count(STALE_STATES)
        self.kill("fake_baxter", "bridge stops commanding (joint states stale > 0.1 s); restart -> robot "
                  "at its initial pose, torque commands resume",
                  lambda: self.bridge_log().count(STALE_STATES) > n_stale,
                  lambda: m.n_states > self.r0["states"] + 50 and m.robot.get("mode") == "torque"
                  and m.n_cmd > self.r0["cmd"] + 300,
                  # no command stamped after the bridge's "joint states stale" line (same clock)
                  still=lambda: m.cmd_stamp <= log_stamps(self.bridge_log(), STALE_STATES)[-1])
        # bag recorder: kill, reindex, restart into a new bag
        from dmp_impedance.bags.reader import bag_info, read_messages

        bag = self.out / "bag_1"
        st.kill("bag_recorder")
        m.reset_window()
        t0 = time.monotonic()
        r = sh([str(Path(sys.executable).parent / "dmp-impedance"), "bag", "reindex", str(bag)])
        info = bag_info(bag) if r.returncode == 0 else None
        n_read = sum(1 for _ in read_messages(bag)) if info else 0
        self.spin(2.0)
        w = m.window()
        st.argv["bag_recorder"] = restarted_recorder_argv(st.argv["bag_recorder"], self.out / "bag_2")
        t_restart = time.monotonic()
        st.start("bag_recorder")
        ok = self.spin(120.0, lambda: st.log_text("bag_recorder").count("recording /robot/joint_states") >= 2)
        self.results["kills"].append({
            "node": "bag_recorder", "expected": "bag recoverable with `dmp-impedance bag reindex` (every finished "
            "chunk); the other nodes unaffected; restart records a new bag",
            "degraded_as_expected": bool(info and info.message_count > 0 and n_read == info.message_count),
            "time_to_degraded_s": round(time.monotonic() - t0, 2), "recovered": ok,
            "time_to_recover_s": round(time.monotonic() - t_restart, 1),
            "reindex": r.stdout.strip().splitlines()[-1] if r.stdout.strip() else r.stderr.strip(),
            "recovered_messages": info.message_count if info else 0, **w})
        print(f"[faults] kill bag_recorder: {self.results['kills'][-1]['reindex']}", flush=True)

    # -- 2. network
    def net(self, label: str, apply: Callable[[], None] | None, seconds: float, kind: str) -> None:
        m = self.mon
        log0 = self.bridge_log()
        holds0, backs0 = log0.count(HOLD), log0.count(BACK)
        g0 = int(m.estimator.get("gap_resets", 0)) + int(m.estimator.get("gaps_bridged", 0))
        m.reset_window()
        err = ""
        try:
            if apply is not None:
                apply()
            self.spin(seconds)
        except RuntimeError as exc:
            err = str(exc)
        finally:
            self.link.clear()
        during = m.window()
        recovered = self.healthy(60.0)
        log1 = self.bridge_log()
        row = {"fault": label, "kind": kind, "seconds": seconds, "error": err,
               "bridge_hold_episodes": log1.count(HOLD) - holds0, "bridge_resumed": log1.count(BACK) - backs0,
               "estimator_gap_events": (int(m.estimator.get("gap_resets", 0))
                                        + int(m.estimator.get("gaps_bridged", 0)) - g0),
               "recovered": recovered, **during}
        print(f"[faults] {label}: holds {row['bridge_hold_episodes']}, est {row['estimator_states']}, age "
              f"{row['cmd_age_ms']}, bounded {row['bounded']}, recovered {recovered} {err}", flush=True)
        self.results["network"].append(row)

    def network(self) -> None:
        self.results["netem"] = self.link.try_netem()
        print(f"[faults] netem: {self.results['netem']}", flush=True)
        self.net("baseline (no fault)", None, 8.0, "none")
        for p in (5, 20, 50):
            self.net(f"random loss {p} % (nft numgen, UDP, both directions)", lambda p=p: self.link.loss(p), 8.0,
                     "loss")
        for s in (0.5, 2.0):
            self.net(f"outage {s} s (100 % drop, both directions)", lambda: self.link.loss(100), s, "outage")
        self.net("congestion: tbf 2 Mbit/s, 200 ms queue (both directions)", lambda: self.link.rate("2mbit", "200ms"),
                 8.0, "delay")
        self.net("congestion: tbf 500 kbit/s, 1 s queue (both directions)", lambda: self.link.rate("500kbit", "1s"),
                 8.0, "delay")

    # -- 3. full disk
    def full_disk(self) -> None:
        from dmp_impedance.bags.reader import bag_info, read_messages

        if self.full_dir is None:
            self.results["full_disk"] = {"skipped": "no tmpfs given (--full-dir)"}
            return
        st = self.stack
        full = self.full_dir / "bag_full"
        ref = self.out / "bag_ref"
        st.argv["rec_ref"] = restarted_recorder_argv(st.argv["bag_recorder"], ref)
        st.argv["rec_full"] = restarted_recorder_argv(st.argv["bag_recorder"], full)
        st.start("rec_ref")
        p = st.start("rec_full")
        ended = self.spin(180.0, lambda: p.poll() is not None)
        self.spin(1.0)
        st.procs["rec_ref"].send_signal(2)
        st.procs["rec_ref"].wait(timeout=30)
        log = st.log_text("rec_full")
        err_lines = [ln for ln in log.splitlines() if "error" in ln.lower() or "not finalized" in ln]
        import shutil

        cli = str(Path(sys.executable).parent / "dmp-impedance")
        r0 = sh([cli, "bag", "reindex", str(full)])          # disk still full: must fail clearly
        copy = self.out / "bag_full_copy"                    # "after freeing space": a copy elsewhere
        shutil.rmtree(copy, ignore_errors=True)
        shutil.copytree(full, copy, ignore=shutil.ignore_patterns("*.truncated"))
        r = sh([cli, "bag", "reindex", str(copy)])
        res: dict[str, Any] = {"tmpfs": sh(["df", "-h", str(self.full_dir)]).stdout.strip().splitlines()[-1],
                               "recorder_exited": ended, "exit_code": p.returncode, "log_lines": err_lines,
                               "traceback": "Traceback" in log,
                               "reindex_in_place_on_full_disk": (r0.stdout + r0.stderr).strip(),
                               "reindex_copy_rc": r.returncode, "reindex_copy": (r.stdout + r.stderr).strip()}
        if r.returncode == 0:
            ref_msgs: dict[str, set[bytes]] = {}
            span: dict[str, list[int]] = {}
            for t, _ty, ns, d in read_messages(ref):
                ref_msgs.setdefault(t, set()).add(bytes(d))
                sp = span.setdefault(t, [ns, ns])
                sp[0], sp[1] = min(sp[0], ns), max(sp[1], ns)
            got = [(t, ns, bytes(d)) for t, _ty, ns, d in read_messages(copy)]
            # the two recorders subscribe at slightly different times: compare where both recorded
            both = [(t, d) for t, ns, d in got if t in span and span[t][0] <= ns <= span[t][1]]
            res.update(recovered_messages=len(got), reference_messages=sum(map(len, ref_msgs.values())),
                       recovered_in_reference_window=len(both),
                       of_which_byte_identical_to_reference=sum(1 for t, d in both if d in ref_msgs[t]),
                       per_topic={t.name: t.message_count for t in bag_info(copy).topics})
        self.results["full_disk"] = res
        print(f"[faults] full disk: {res}", flush=True)

    def run(self) -> dict[str, Any]:
        t0 = time.monotonic()
        try:
            self.up()
            self.kills()
            self.network()
            self.full_disk()
        finally:
            codes = self.stack.stop_all()
            if self.mon is not None:
                self.mon.close()
            self.results["exit_codes"] = codes
        self.results["wall_time_s"] = round(time.monotonic() - t0, 1)
        return self.results


# =========================================================================== report
def markdown(res: dict[str, Any]) -> str:
    out = [f"- date: {res['date']}", f"- machine: {res['machine']}", f"- campaign wall time: {res['wall_time_s']} s",
           f"- `tc netem`: {res.get('netem', '?')}", "",
           "### Node kills (SIGKILL during a torque-mode execution, then restart)", "",
           "| node killed | expected | degraded as expected | bounded torque | max \\|tau\\|/limit "
           "| max \\|qd\\| [rad/s] "
           "| recovered after restart | time to recover |",
           "|---|---|---|---|---|---|---|---|"]
    for r in res["kills"]:
        out.append(f"| {r['node']} | {r['expected']} | {'yes' if r['degraded_as_expected'] else 'NO'} "
                   f"({r['time_to_degraded_s']} s) | {'yes' if r['bounded'] else 'NO'} | {r['max_tau_over_limit']} | "
                   f"{r['max_abs_qd']} | {'yes' if r['recovered'] else 'NO'} | {r['time_to_recover_s']} s |")
    out += ["", "### Network faults on the veth (both directions)", "",
            "| fault | bridge hold episodes / resumed | estimator states seen (status msgs) | estimator gap events "
            "| torque-command age at the monitor p50 / p99 / max [ms] (*) | commands seen | bounded torque "
            "| recovered |",
            "|---|---|---|---|---|---|---|---|"]
    for r in res["network"]:
        a = r["cmd_age_ms"]
        age = f"{a['p50']} / {a['p99']} / {a['max']}" if a else "-"
        states = ", ".join(f"{k} {v}" for k, v in sorted(r["estimator_states"].items()))
        out.append(f"| {r['fault']}{' (' + r['error'] + ')' if r['error'] else ''} | {r['bridge_hold_episodes']} / "
                   f"{r['bridge_resumed']} | {states} | {r['estimator_gap_events']} | {age} | {r['commands']} | "
                   f"{'yes' if r['bounded'] else 'NO'} | {'yes' if r['recovered'] else 'NO'} |")
    out += ["", "(*) receive time at the campaign's Python monitor on the learning host minus the bridge's stamp: "
            "includes the monitor's own queueing of the 1 kHz command stream, so it is an upper bound of the "
            "robot -> learning-host delivery delay, not the network latency."]
    fd = res.get("full_disk") or {}
    out += ["", "### Full disk while recording", "", "```", json.dumps(fd, indent=2), "```"]
    return "\n".join(out) + "\n"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=Path("/tmp/dmp_fault_campaign"))
    ap.add_argument("--robot-ns", default="dmp_frobot")
    ap.add_argument("--learn-ns", default="dmp_flearn")
    ap.add_argument("--robot-dev", default="dmp_fr")
    ap.add_argument("--learn-dev", default="dmp_fl")
    ap.add_argument("--full-dir", type=Path, default=None, help="small tmpfs for the full-disk fault")
    ap.add_argument("--only", default="", help="comma list of phases: kills,network,full_disk")
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    link = Link([(args.robot_ns, args.robot_dev), (args.learn_ns, args.learn_dev)])
    link.clear()
    c = Campaign(args.out, args.robot_ns, link, args.full_dir)
    if args.only:
        phases = set(args.only.split(","))
        for ph in ("kills", "network", "full_disk"):
            if ph not in phases:
                setattr(c, ph, lambda: None)
    load0 = os.getloadavg()[0]
    res = c.run()
    cpu = next((ln.split(":", 1)[1].strip() for ln in Path("/proc/cpuinfo").read_text().splitlines()
                if ln.startswith("model name")), "?")
    res["date"] = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    res["machine"] = f"{platform.node()}, {cpu}, {os.cpu_count()} cores, Linux {platform.release()}, load average " \
                     f"{load0:.1f} at the start, {os.getloadavg()[0]:.1f} at the end (other sessions' runs included)"
    (args.out / "fault_results.json").write_text(json.dumps(res, indent=2, default=str))
    text = markdown(res)
    (args.out / "fault_results.md").write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
