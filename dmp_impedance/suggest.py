"""The "did you mean ...?" hint of every file validator (object, goal and mapping files)."""
from __future__ import annotations

import difflib
from typing import Iterable


def closest_hint(name: str, known: Iterable[str]) -> str:
    """``" (did you mean KEY?)"`` for the known key closest to ``name``, or ``""`` if none is close."""
    near = difflib.get_close_matches(str(name), sorted(known), n=1)
    return f" (did you mean {near[0]}?)" if near else ""
