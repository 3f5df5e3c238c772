"""Message definitions as rosbag2 stores them (its LocalMessageDefinitionSource), RIHS01 type hashes, and
the dac_msgs/Transition definitions the demonstration reader accepts (the current one and the legacy ones)."""

from __future__ import annotations

import json
import os
import re
import sys
from pathlib import Path

from dac_ros.bags.errors import UnknownMessageTypeError
from dac_ros.types import TRANSITION_WIRE

# ---- message definitions (rosbag2's LocalMessageDefinitionSource) ----------------------------------------

_REPO_MSGS = Path(__file__).resolve().parents[2] / "msgs" / "msg"
_PRIMITIVES = {
    "bool",
    "byte",
    "char",
    "float32",
    "float64",
    "int8",
    "uint8",
    "int16",
    "uint16",
    "int32",
    "uint32",
    "int64",
    "uint64",
    "string",
    "wstring",
}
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
    raise UnknownMessageTypeError(
        f"no .msg definition of {type_name} under share/{pkg}/{ns}/ of "
        f"{[str(s) for s in _share_dirs()]} (is AMENT_PREFIX_PATH set?)"
    )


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

TRANSITION_FIELDS = [(kind, name) for name, kind in TRANSITION_WIRE]
"""The fields dac_ros.bags.cdr reads and writes, in msgs/msg/Transition.msg order (checked on every read)."""

_BODY_TEXT = (
    "uint64 seq              # per-actor sequence number, starts at 0 and increases by one per message\n"
    "string actor_id         # which actor/sim pair produced this step\n"
    "{episode_id}\n"
    "uint32 step             # step index inside the episode (0 = first action of the episode)\n"
    "uint64 policy_version   # version of the policy weights that chose the action (0 = random warm-up)\n"
    "string task             # task name, e.g. Hopper-v5\n"
    "float32[] obs           # observation s_t\n"
    "float32[] action        # action a_t in the environment's action space\n"
    "float32 reward          # delayed (sparse) reward paid at this step; 0 inside a window\n"
    "float32 true_reward     # undelayed environment reward (for reporting only; learners must not use it)\n"
    "float32[] next_obs      # observation s_{{t+1}} (the true final observation on termination/truncation)\n"
    "bool terminated         # s_{{t+1}} is terminal (no bootstrapping)\n"
    "bool truncated          # the episode was cut by the time limit (bootstrapping allowed)\n"
)
_FIRST_LINE = "# One environment step as seen by the learner (also used for demonstrations on /dac/demonstrations).\n"

LEGACY_TRANSITION_DEFINITIONS = {
    "RIHS01_582f69a8b439090309ef689e28ef201c5ae5b548a59f1e23793d6a02f585da79": _FIRST_LINE
    + _BODY_TEXT.format(episode_id="uint64 episode_id       # per-actor episode counter"),
    "RIHS01_b4bc72b4356efa25ee604af8c417b42934b3521c0da6f2b0c0b7b0e8ebb695ea": _FIRST_LINE
    + _BODY_TEXT.format(episode_id="int64 episode_id        # per-actor episode counter"),
}
"""Earlier dac_msgs/Transition definitions whose bags still read, by RIHS01 type hash: the exact .msg text. Both
are without the header (the codec reads them as types.TRANSITION_WIRE_NO_HEADER, each Transition with NO_HEADER).
RIHS01_582f...: `uint64 episode_id` (the shipped bags/*/ were written with it); the 8 bytes are read as int64, which
is the same CDR size and alignment. RIHS01_b4bc...: `int64 episode_id`, what this project wrote before the header
(docs/bags.md, "Reading")."""


def transition_definition_problem(definition: str, encoding: str, type_hash: str) -> str | None:
    """Why a bag's Transition schema (`definition` in `encoding`, channel `type_hash`) is not one the codec
    reads, or None: the current TRANSITION_FIELDS (any hash, as rosbag2 may not know it), or the fields of a
    legacy definition with that definition's hash or none."""
    fields = msg_fields(definition) if encoding == "ros2msg" else []
    if fields == TRANSITION_FIELDS:
        return None
    for legacy_hash, text in LEGACY_TRANSITION_DEFINITIONS.items():
        if fields == msg_fields(text):
            if type_hash in ("", legacy_hash):
                return None
            return f"its fields are those of the legacy definition {legacy_hash}, but its type hash is {type_hash}"
    missing = [f"{t} {n}" for t, n in TRANSITION_FIELDS if (t, n) not in fields]
    extra = [f"{t} {n}" for t, n in fields if (t, n) not in TRANSITION_FIELDS]
    return (
        f"missing: {', '.join(missing) or '-'}; extra: {', '.join(extra) or '-'}"
        f"{'' if missing or extra else '; fields in another order'}"
    )


def transition_has_header(definition: str, encoding: str) -> bool:
    """True when a bag's Transition schema (one transition_definition_problem accepts) is the current layout with
    the std_msgs/Header; False for a legacy one recorded without it."""
    return encoding == "ros2msg" and msg_fields(definition) == TRANSITION_FIELDS
