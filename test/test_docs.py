"""Documentation and parameter files stay consistent with the code."""
from __future__ import annotations

import importlib
import subprocess
import sys

import yaml

from conftest import ROOT


def node_class(name: str):
    from dmp_impedance.nodes.params import ParamNode

    mod = importlib.import_module(f"dmp_impedance.nodes.{name}")
    return next(v for v in vars(mod).values() if isinstance(v, type) and issubclass(v, ParamNode)
                and v is not ParamNode and v.__module__ == mod.__name__)


def test_parameter_reference_is_current() -> None:
    res = subprocess.run([sys.executable, str(ROOT / "tools" / "gen_docs.py"), "--check"], cwd=ROOT)
    assert res.returncode == 0, "docs/PARAMETERS.md is stale: run tools/gen_docs.py"


def test_node_parameter_files_name_declared_parameters_with_valid_values() -> None:
    checked = 0
    for path in sorted((ROOT / "config").glob("*.yaml")) + sorted((ROOT / "config" / "goals").glob("*.yaml")):
        doc = yaml.safe_load(path.read_text())
        if not isinstance(doc, dict) or not all(isinstance(v, dict) and "ros__parameters" in v for v in doc.values()):
            continue  # a data file (stiffness mapping), not a parameter file
        for node_name, section in doc.items():
            cls = node_class(node_name)
            specs = {p.name: p for p in cls.PARAMS}
            for key, value in section["ros__parameters"].items():
                assert key in specs, f"{path.name}: {node_name} has no parameter '{key}'"
                if value == [] or value is None:
                    continue
                reason = specs[key].validate(value)
                assert reason is None, f"{path.name}: {key}: {reason}"
                checked += 1
    assert checked > 30


def test_interface_page_names_every_executable_and_topic() -> None:
    from dmp_impedance import topics

    page = (ROOT / "docs" / "ROS_INTERFACE.md").read_text()
    for exe in ("fake_baxter", "emg_publisher", "stiffness_estimator", "dmp_planner", "impedance_bridge",
                "bag_recorder", "bag_player", "teleop_demonstrator", "dmp-impedance"):
        assert f"`{exe}`" in page, exe
    for name, value in vars(topics).items():
        if name.isupper() and isinstance(value, str) and value.startswith("/"):
            assert f"`{value}" in page, f"topic {value} missing from the interface table of docs/ROS_INTERFACE.md"


def test_readme_is_the_newcomers_page() -> None:
    readme = (ROOT / "README.md").read_text()
    assert "bash tools/run.sh demo" in readme and "bash tools/run.sh test" in readme
    assert len(readme.splitlines()) <= 300, "README.md is for newcomers: reference material goes to docs/"
    for page in ("ROS_INTERFACE", "BAGS", "SEMG", "FAKE_BAXTER", "DMP", "RELIABILITY", "BENCHMARKS", "DECISIONS",
                 "LOCKSTEP"):
        assert f"](docs/{page}.md" in readme, f"README.md does not link docs/{page}.md"


def _anchor(heading: str) -> str:
    """GitHub's anchor of a Markdown heading: lower case, punctuation dropped, spaces -> '-'."""
    text = heading.strip().lower()
    return "".join(c for c in text if c.isalnum() or c in " -_").replace(" ", "-")


def _links(path):
    import re

    text = re.sub(r"```.*?```", "", path.read_text(), flags=re.S)   # no links inside code blocks
    return re.findall(r"\]\(([^)\s]+)\)", text)


def test_every_link_from_the_readme_and_docs_resolves() -> None:
    """Every relative link of README.md and docs/*.md names an existing file (and heading)."""
    checked = 0
    for doc in [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]:
        for link in _links(doc):
            if "://" in link or link.startswith("mailto:"):
                continue
            target, _, anchor = link.partition("#")
            path = (doc.parent / target).resolve() if target else doc
            assert path.exists(), f"{doc.relative_to(ROOT)}: link {link} -> {target} does not exist"
            if anchor and path.suffix == ".md":
                anchors = {_anchor(line.lstrip("#")) for line in path.read_text().splitlines()
                           if line.startswith("#")}
                assert anchor in anchors, f"{doc.relative_to(ROOT)}: link {link}: no heading #{anchor}"
            checked += 1
    assert checked > 15
