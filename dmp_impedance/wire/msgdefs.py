"""Message definitions for bag schemas, built from the installed interface files (no rclpy).

rosbag2 stores, for every topic type, a ``ros2msg`` schema: the complete message definition
(the type's ``.msg`` text plus the text of every message type it uses, recursively). This module
rebuilds that text exactly the way rosbag2's ``LocalMessageDefinitionSource`` does
(``rosbag2_cpp/message_definitions/local_message_definition_source.cpp``):

1. the root ``.msg`` file, verbatim (comments and trailing newline included);
2. for every dependency, depth-first, each type only once, the dependencies of one file being
   visited in sorted order: ``"\\n" + "=" * 80 + "\\n" + "MSG: pkg/Type\\n" + <that .msg verbatim>``
   (the name is written as it appears in the field declaration, without ``/msg/``).

Dependencies are the field types found by rosbag2's regular expression
``(?:^|\\n)\\s*([a-zA-Z0-9_/]+)(?:\\[[^\\]]*\\])?\\s+`` that are not primitive; a bare ``Type`` is
qualified with the package of the file that uses it.

The interface files are looked up in ``<prefix>/share/<pkg>/msg/<Type>.msg`` for every prefix
of ``AMENT_PREFIX_PATH``, then ``$VIRTUAL_ENV`` and ``sys.prefix`` (the ROS 2 wheels install
the ``.msg``/``.json`` files under the virtual environment's ``share``). When a file is missing,
the ``rosbags`` Jazzy type store is used as a fallback (normalized text, same structure).

The RIHS01 type hash (``topic_type_hash`` / ``type_description_hash``) comes from the
``share/<pkg>/msg/<Type>.json`` file written by rosidl, or from ``rosbags``' ``hash_rihs01``.
"""
from __future__ import annotations

import functools
import json
import os
import re
import sys
from pathlib import Path

__all__ = [
    "DefinitionNotFound",
    "find_interface_file",
    "message_definition",
    "normalize_type_name",
    "share_prefixes",
    "type_hash",
]

SEPARATOR = "=" * 80
_MSG_FIELD_TYPE = re.compile(r"(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+")
_PRIMITIVES = frozenset({
    "bool", "byte", "char", "float32", "float64", "int8", "uint8",
    "int16", "uint16", "int32", "uint32", "int64", "uint64", "string",
})
_NAME = r"[a-zA-Z][a-zA-Z0-9_]*"
_TYPE_2 = re.compile(rf"^({_NAME})/({_NAME})$")
_TYPE_3 = re.compile(rf"^({_NAME})/({_NAME})/({_NAME})$")
_MAX_DEPTH = 50


class DefinitionNotFound(LookupError):
    """No interface file (and no fallback) for a message type."""


def normalize_type_name(type_name: str) -> str:
    """``pkg/Type`` or ``pkg/msg/Type`` -> ``pkg/msg/Type`` (raises ValueError when unparseable)."""
    m = _TYPE_3.match(type_name)
    if m:
        return type_name
    m = _TYPE_2.match(type_name)
    if m:
        return f"{m.group(1)}/msg/{m.group(2)}"
    raise ValueError(f"invalid message type name '{type_name}' (expected pkg/msg/Type)")


def _split(type_name: str) -> tuple[str, str, str]:
    pkg, kind, name = normalize_type_name(type_name).split("/")
    return pkg, kind, name


def share_prefixes() -> list[Path]:
    """Install prefixes searched for ``share/<pkg>/...`` interface files, in order."""
    out: list[Path] = []
    for entry in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep):
        if entry:
            out.append(Path(entry))
    for prefix in (os.environ.get("VIRTUAL_ENV"), sys.prefix):
        if prefix:
            out.append(Path(prefix))
    seen: set[Path] = set()
    unique = []
    for p in out:
        if p not in seen:
            seen.add(p)
            unique.append(p)
    return unique


@functools.lru_cache(maxsize=512)
def find_interface_file(type_name: str, ext: str = ".msg") -> Path | None:
    """Path of ``share/<pkg>/<kind>/<Type><ext>`` in the first prefix that has it, else None."""
    pkg, kind, name = _split(type_name)
    for prefix in share_prefixes():
        path = prefix / "share" / pkg / kind / f"{name}{ext}"
        if path.is_file():
            return path
    return None


def _dependencies(text: str, package: str) -> list[str]:
    deps = set()
    for m in _MSG_FIELD_TYPE.finditer(text):
        t = m.group(1)
        if t in _PRIMITIVES:
            continue
        deps.add(t if "/" in t else f"{package}/{t}")
    return sorted(deps)


def _from_files(root: str) -> str:
    seen: set[str] = set()
    cache: dict[str, str] = {}

    def load(type_name: str) -> str:
        if type_name not in cache:
            path = find_interface_file(type_name)
            if path is None:
                raise DefinitionNotFound(type_name)
            cache[type_name] = path.read_text(encoding="utf-8")
        return cache[type_name]

    def append(type_name: str, depth: int) -> str:
        if depth <= 0:
            raise DefinitionNotFound(f"max recursion depth resolving {root}")
        text = load(type_name)
        result = text
        for dep in _dependencies(text, _split(type_name)[0]):
            if dep not in seen:
                seen.add(dep)
                result += "\n" + SEPARATOR + "\nMSG: " + dep + "\n" + append(dep, depth - 1)
        return result

    return append(root, _MAX_DEPTH)


@functools.lru_cache(maxsize=1)
def jazzy_typestore():
    """rosbags' Jazzy type store, built once per process (~0.08 CPU-s): the bag readers' decoder
    and the fallback where an interface file is missing."""
    from rosbags.typesys import Stores, get_typestore  # noqa: PLC0415

    return get_typestore(Stores.ROS2_JAZZY)


@functools.lru_cache(maxsize=256)
def message_definition(type_name: str) -> tuple[str, str]:
    """Complete ``(encoding, text)`` schema of ``type_name`` as rosbag2 stores it.

    ``encoding`` is ``ros2msg``; the text is built from the installed ``.msg`` files (rosbags'
    normalized definition when a file is missing). Raises :class:`DefinitionNotFound` when
    neither source knows the type, ValueError when the name does not parse.
    """
    full = normalize_type_name(type_name)
    try:
        return "ros2msg", _from_files(full)
    except DefinitionNotFound:
        pass
    try:
        text, _ = jazzy_typestore().generate_msgdef(full, ros_version=2)
    except Exception as exc:  # noqa: BLE001 - rosbags raises its own TypesysError
        raise DefinitionNotFound(f"no message definition for {full}: {exc}") from None
    return "ros2msg", text


@functools.lru_cache(maxsize=256)
def type_hash(type_name: str) -> str:
    """RIHS01 type hash string of ``type_name`` (``""`` when it cannot be determined)."""
    full = normalize_type_name(type_name)
    path = find_interface_file(full, ".json")
    if path is not None:
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
            for entry in data.get("type_hashes", []):
                if entry.get("type_name") == full:
                    return str(entry["hash_string"])
        except (OSError, ValueError, KeyError):
            pass
    try:
        return str(jazzy_typestore().hash_rihs01(full))
    except Exception:  # noqa: BLE001 - unknown type: the hash is optional in the bag
        return ""
