"""Message definitions as rosbag2 stores them (its LocalMessageDefinitionSource), RIHS01 type hashes, and
the fields of dac_msgs/Transition the demonstration codec reads."""

from __future__ import annotations

import json
import os
import re
import sys
from pathlib import Path

from dac_ros.bags.errors import UnknownMessageTypeError

# ---- message definitions (rosbag2's LocalMessageDefinitionSource) ----------------------------------------

_REPO_MSGS = Path(__file__).resolve().parents[2] / "msgs" / "msg"
_PRIMITIVES = {"bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16", "int32",
               "uint32", "int64", "uint64", "string", "wstring"}
# rosbag2: MSG_FIELD_TYPE_REGEX, field types at the start of a line ("foo_msgs/Bar" in "foo_msgs/Bar[] bar")
_MSG_FIELD_TYPE = re.compile(r"(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+")
_SEPARATOR = "=" * 80 + "\n"


def _share_dirs() -> list[Path]:
    """share/ folders searched for interface files: AMENT_PREFIX_PATH, then this interpreter's prefix."""
    prefixes = [p for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    prefixes.append(sys.prefix)
    return [Path(p) / "share" for p in dict.fromkeys(prefixes)]


def _split_type(type_name: str) -> tuple[str, str, str]:
    parts = type_name.split("/")
    if len(parts) == 2:
        return parts[0], "msg", parts[1]
    if len(parts) == 3:
        return parts[0], parts[1], parts[2]
    raise UnknownMessageTypeError(f"{type_name!r} is not a message type name (pkg/msg/Type)")


def find_msg_file(type_name: str) -> Path:
    """The .msg file of `type_name` (pkg/msg/Type or pkg/Type): share/<pkg>/msg/ of an ament prefix, else
    (for dac_msgs) the checkout's msgs/msg/."""
    pkg, ns, name = _split_type(type_name)
    for share in _share_dirs():
        f = share / pkg / ns / f"{name}.msg"
        if f.is_file():
            return f
    if pkg == "dac_msgs" and (_REPO_MSGS / f"{name}.msg").is_file():
        return _REPO_MSGS / f"{name}.msg"
    raise UnknownMessageTypeError(f"no .msg definition of {type_name} under share/{pkg}/{ns}/ of "
                                  f"{[str(s) for s in _share_dirs()]} (is AMENT_PREFIX_PATH set?)")


def _msg_dependencies(text: str, package: str) -> list[str]:
    """rosbag2 parse_msg_dependencies: non-primitive field types, package-qualified, sorted as std::set."""
    deps = set()
    for m in _MSG_FIELD_TYPE.finditer(text):
        t = m.group(1)
        if t in _PRIMITIVES:
            continue
        deps.add(t if "/" in t else f"{package}/{t}")
    return sorted(deps)


def message_definition(type_name: str) -> str:
    """The complete `ros2msg` definition of `type_name`, concatenated exactly as rosbag2 does: the type's
    .msg text, then for each dependency (depth first, each once) a line of 80 '=', a line
    `MSG: <pkg>/<Type>` (the name as written in the field) and that type's .msg text."""
    seen: set[str] = set()

    def append(name: str, depth: int) -> str:
        if depth <= 0:
            raise UnknownMessageTypeError(f"message definition of {type_name} nests too deep")
        text = find_msg_file(name).read_text()
        out = text
        for dep in _msg_dependencies(text, _split_type(name)[0]):
            if dep not in seen:
                seen.add(dep)
                out += "\n" + _SEPARATOR + f"MSG: {dep}\n" + append(dep, depth - 1)
        return out

    return append(type_name, 50)


def type_description_hash(type_name: str) -> str:
    """RIHS01 type hash of `type_name` from the rosidl-generated share/<pkg>/msg/<Type>.json; '' if absent
    (rosbag2 writes '' when it does not know the hash)."""
    pkg, ns, name = _split_type(type_name)
    full = f"{pkg}/{ns}/{name}"
    for share in _share_dirs():
        f = share / pkg / ns / f"{name}.json"
        if f.is_file():
            try:
                for h in json.loads(f.read_text()).get("type_hashes", []):
                    if h.get("type_name") == full:
                        return str(h["hash_string"])
            except (json.JSONDecodeError, KeyError, TypeError, AttributeError):
                return ""
    return ""


def msg_fields(definition: str) -> list[tuple[str, str]]:
    """(type, name) of the top-level fields of a .msg text or a concatenated ros2msg definition
    (comments, constants and dependency sections dropped)."""
    fields = []
    for line in definition.split("\n" + "=" * 80)[0].splitlines():
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        parts = line.split()
        if len(parts) < 2 or "=" in parts[1] or (len(parts) > 2 and parts[2].startswith("=")):
            continue  # constant definition
        fields.append((parts[0], parts[1]))
    return fields


# ---- the dac_msgs/Transition definitions the demonstration codec reads ------------------------------------

TRANSITION_FIELDS = [
    ("uint64", "seq"), ("string", "actor_id"), ("uint64", "episode_id"), ("uint32", "step"),
    ("uint64", "policy_version"), ("string", "task"), ("float32[]", "obs"), ("float32[]", "action"),
    ("float32", "reward"), ("float32", "true_reward"), ("float32[]", "next_obs"), ("bool", "terminated"),
    ("bool", "truncated"),
]
"""The fields dac_ros.bags.cdr reads and writes, in msgs/msg/Transition.msg order (checked on every read)."""
