"""Reading the package's YAML files (models, goals, objects, mappings, calibrations) with one-line
errors: every failure is a ``ValueError`` that names the file and what was expected."""
from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml


def read_yaml_mapping(path: str | Path, what: str, *, empty_ok: bool = False) -> dict[str, Any]:
    """The top-level mapping of the YAML file ``path`` (``what`` names the kind of file in errors).

    Raises ``ValueError`` when the file cannot be read ("cannot read ..."), is not valid YAML (the
    parser's first line) or does not hold a mapping; an empty file is ``{}`` if ``empty_ok``.
    """
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ValueError(f"cannot read {what} {p}: {exc.strerror or exc}") from None
    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ValueError(f"{what} {p}: not valid YAML ({str(exc).splitlines()[0]})") from None
    if doc is None and empty_ok:
        return {}
    if not isinstance(doc, dict):
        raise ValueError(f"{what} {p}: expected a mapping")
    return doc
