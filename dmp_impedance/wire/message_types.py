"""Message type lookup: ``pkg/msg/Type`` -> the installed rclpy message class, imported safely."""
from __future__ import annotations

import importlib
import importlib.util
from pathlib import Path

from dmp_impedance.bags.errors import BagError
from dmp_impedance.wire import msgdefs


def message_class(type_name: str) -> type:
    """The rclpy message class of ``pkg/msg/Type`` (imports the generated Python package)."""
    pkg, kind, name = msgdefs.normalize_type_name(type_name).split("/")
    # type names come from bag files and the DDS graph: import only a generated interface package
    # (<pkg>/msg|srv|action/__init__.py found without running anything), never an arbitrary module
    spec = importlib.util.find_spec(pkg) if kind in ("msg", "srv", "action") else None
    if spec is None or not any((Path(loc) / kind / "__init__.py").is_file()
                               for loc in (spec.submodule_search_locations or ())):
        raise BagError(f"message type {type_name} is not installed (no interface package "
                       f"{pkg}/{kind})")
    try:
        return getattr(importlib.import_module(f"{pkg}.{kind}"), name)
    except (ImportError, AttributeError):
        raise BagError(f"message type {type_name} is not installed (no Python module "
                       f"{pkg}.{kind}.{name})") from None
