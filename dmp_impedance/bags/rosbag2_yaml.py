"""YAML formatted the way rosbag2 writes it (block style, indented lists, ``~`` for null,
no anchors), for ``metadata.yaml`` and the QoS strings."""
from __future__ import annotations

from typing import Any

import yaml


class Rosbag2Dumper(yaml.SafeDumper):
    """Block style, indented sequences like yaml-cpp, no anchors/aliases, ``~`` for null."""

    def ignore_aliases(self, data: Any) -> bool:  # noqa: ARG002
        return True

    def increase_indent(self, flow: bool = False, indentless: bool = False) -> Any:  # noqa: ARG002
        return super().increase_indent(flow, False)


Rosbag2Dumper.add_representer(type(None), lambda d, _: d.represent_scalar("tag:yaml.org,2002:null", "~"))


def dump_yaml(data: Any) -> str:
    return yaml.dump(data, Dumper=Rosbag2Dumper, sort_keys=False, default_flow_style=False,
                     allow_unicode=True, width=4096)
