"""Regenerate docs/PARAMETERS.md from the nodes' declared parameters (the single source).

Run: .venv/bin/python tools/gen_docs.py   (test/test_docs.py checks the file is current)
"""
from __future__ import annotations

import importlib
import sys
from pathlib import Path

from dmp_impedance.nodes.params import _TYPE_NAMES, ParamNode

NODES = ["fake_baxter", "emg_publisher", "stiffness_estimator", "dmp_planner", "impedance_bridge",
         "bag_recorder", "bag_player", "teleop_demonstrator"]
OUT = Path(__file__).resolve().parent.parent / "docs" / "PARAMETERS.md"


def render() -> str:
    lines = ["# Node parameters", "",
             "Generated from the nodes' parameter declarations by `tools/gen_docs.py`; `<executable> --help`",
             "prints the same. Set them with `--ros-args -p name:=value` or `--params-file file.yaml`",
             "(`node_name: ros__parameters: ...`); read-only ones only at start-up. **safety** marks the",
             "parameters that bound what the arm may do (torque, stiffness and input bounds, watchdogs, rate",
             "limits, the stiffness source): read-only, fixed once the node has started; a run-time change is",
             "refused and logged ([SECURITY.md](SECURITY.md#safety-bounds-fixed-at-start)).", ""]
    for name in NODES:
        mod = importlib.import_module(f"dmp_impedance.nodes.{name}")
        cls = next(v for v in vars(mod).values()
                   if isinstance(v, type) and issubclass(v, ParamNode) and v is not ParamNode
                   and v.__module__ == mod.__name__)
        lines += [f"## {name} (node `{cls.NODE_NAME}`)", "",
                  "| parameter | type | default | unit | range / choices | description |",
                  "|---|---|---|---|---|---|"]
        for p in cls.PARAMS:
            rng = ""
            if p.min is not None or p.max is not None:
                rng = f"[{'-inf' if p.min is None else p.min}, {'inf' if p.max is None else p.max}]"
            if p.choices:
                rng = ", ".join(p.choices)
            if p.length:
                rng = (rng + f" (length {p.length})").strip()
            mark = " (**safety**, read-only)" if p.safety else " (read-only)" if p.read_only else ""
            desc = p.description.replace("|", "\\|") + mark
            default = repr(p.default).replace("|", "\\|")
            lines.append(f"| `{p.name}` | {_TYPE_NAMES[p.ptype]} | `{default}` | {p.unit} | {rng} | {desc} |")
        lines.append("")
    return "\n".join(lines)


if __name__ == "__main__":
    text = render()
    if "--check" in sys.argv:
        sys.exit(0 if OUT.exists() and OUT.read_text() == text else 1)
    OUT.write_text(text)
    print(f"wrote {OUT}")
