"""The Markdown tables of a campaign summary (the measured part of benchmarks/FUZZ_RESULTS.md)."""
from __future__ import annotations

import contextlib

import os
import platform
from collections import Counter
from pathlib import Path
from typing import Any


from dmp_impedance.testing.fuzz.messages import TOPICS

def machine() -> str:
    cpu = ""
    with contextlib.suppress(OSError, StopIteration):
        cpu = next(ln.split(":", 1)[1].strip() for ln in Path("/proc/cpuinfo").read_text().splitlines()
                   if ln.startswith("model name"))
    return (f"{platform.node()}: {cpu}, {os.cpu_count()} cores, Python {platform.python_version()}, "
            f"{platform.platform()}")


def render_report(summary: dict[str, Any], fixes: str = "") -> str:  # noqa: ARG001 - kept for callers
    """Markdown tables of a campaign summary (the measured part of ``FUZZ_RESULTS.md``)."""
    s = summary
    all_cases = (s['topic_cases_total'] + sum(s['type_confusion_cases'].values()) + s['param_cases_total']
                 + s['startup_cases_total'])
    lines = [f"Run: `benchmarks/fuzz_campaign.py --seed {s['seed']} --duration {s['duration_s']:g} "
             f"--rate {s['rate_hz']:g}` ({s.get('args', '')}), {s['wall_s']:.0f} s wall, {s['date']}.",
             f"Machine: {s['machine']}.", ""]
    m = s["monitored"]
    lines += ["| total | cases |", "|---|---|",
              f"| topic messages (random / extreme / malformed) | {s['topic_cases_total']} |",
              f"| type-confusion messages (second type on a topic) | {sum(s['type_confusion_cases'].values())} |",
              f"| parameter sets ({s['params_fuzzed']} parameters of {len(s['param_cases_per_node'])} nodes) | "
              f"{s['param_cases_total']} |",
              f"| start-up parameter sets (processes) | {s['startup_cases_total']} |",
              f"| **all cases** | **{all_cases}** |",
              "", "| monitor | count |", "|---|---|",
              f"| bridge torque commands judged / sent by the bridge | {m.get('bridge_commands', 0)} / "
              f"{m.get('bridge_commands_sent', '?')} |",
              f"| NaN or out-of-limit torque commands | {m.get('bridge_bad_commands', 0)} |",
              f"| largest abs(tau) / effort limit | {m.get('bridge_max_effort_permille', 0) / 1000:.3f} |",
              f"| fake_baxter joint states judged (finite) | {m.get('robot_joint_states', 0)} |",
              f"| planner setpoints / stiffness judged | {m.get('planner_setpoints', 0)} / "
              f"{m.get('/dmp/stiffness', 0)} |",
              f"| estimator joint stiffness judged (within mapping bounds) | {m.get('/stiffness/joint', 0)} |",
              f"| violations | {len(s['violations'])} |", ""]
    lines += ["| topic | subscriber(s) | messages |", "|---|---|---|"]
    subs = {t.topic: ", ".join(t.subscribers) for t in TOPICS}
    for topic, n in sorted(s["topic_cases"].items(), key=lambda kv: -kv[1]):
        lines.append(f"| `{topic}` | {subs.get(topic, '')} | {n} |")
    for k, n in sorted(s["type_confusion_cases"].items()):
        lines.append(f"| `{k}` | (DDS does not deliver it; bag_recorder skips the topic) | {n} |")
    lines += ["", "| node | parameters | sets tried | accepted | rejected (all with a reason) |",
              "|---|---|---|---|---|"]
    nparams = Counter(k.split("/")[0] for k in s["param_cases"])
    for node, c in s["param_cases_per_node"].items():
        lines.append(f"| {node} | {nparams[node]} | {c['tried']} | {c['accepted']} | {c['rejected']} |")
    lines += ["", "<details><summary>every parameter: tried / accepted / rejected</summary>", "",
              "| parameter | tried | accepted | rejected | sample reason |", "|---|---|---|---|---|"]
    for key, (t, a, r) in s["param_cases"].items():
        reason = (s["param_reason_samples"].get(key) or [""])[-1].replace("|", "\\|").replace("\n", " ")[:110]
        lines.append(f"| `{key}` | {t} | {a} | {r} | {reason} |")
    lines += ["", "</details>", ""]
    if s["startup_cases"]:
        ok = sum(1 for c in s["startup_cases"] if c["ok"])
        lines += [f"Start-up cases: {ok} of {len(s['startup_cases'])} exited with code 2 and one `error:` line, "
                  "no traceback.", "", "<details><summary>start-up cases</summary>", "",
                  "| node | arguments | exit | error line |", "|---|---|---|---|"]
        for c in s["startup_cases"]:
            err = c["error"].replace("|", "\\|").replace("\n", " ")[:150]
            lines.append(f"| {c['node']} | `{c['args'][:80]}` | {c['rc']} | {err} |")
        lines += ["", "</details>", ""]
    rec = s["recovery"]
    lines += [f"Recovery after the fuzzing: planner restarted {rec.get('planner_restarted')}, bridge commands "
              f"after recovery {rec.get('bridge_commands_after_recovery')}, estimator {rec.get('estimator_state')}, "
              f"dead nodes {rec.get('dead_nodes')}; exit codes after SIGINT {s['exit_codes']}; bag messages "
              f"{rec.get('bag_messages')}.", ""]
    if s["violations"]:
        lines += ["Violations:", ""] + [f"* {v}" for v in s["violations"]] + [""]
    return "\n".join(lines)


