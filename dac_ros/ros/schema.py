"""The nodes' parameters without rclpy: what every node declares (every RunConfig field, every field of the
algorithm's config with its Table 1 defaults, the node's settings, the Rerun options), read from the same
dataclass fields the nodes declare them from (`dac_ros.ros.params` declares them on a node). The launcher,
a node's command line (`--help`, the checks made before rclpy starts) and the tests use this module, so a
bad value or an unknown name is refused in a second, before any node, compile or DDS participant starts.

ROS command-line values (`-p name:=value`) and params-file values are typed as rcl types them: YAML, with
numbers such as 1e-3 read as floats (rcl's own number parsing)."""

from __future__ import annotations

import dataclasses
import difflib
import re
import textwrap
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from dac_ros.config import CONFIGS, RERUN_PARAMS, AlgoConfig, RerunConfig, RunConfig, config_for
from dac_ros.fields import NONNEGATIVE, check_value, chosen, field_docs, field_types, ranged, validate

__all__ = [
    "NodeSettings",
    "ParamSpec",
    "ParameterError",
    "RERUN",
    "RUNTIME",
    "NODE_SPECS",
    "RERUN_SPECS",
    "find_spec",
    "coerce",
    "node_specs",
    "known_names",
    "check_parameters",
    "parse_ros_args",
    "RosArgs",
    "describe_spec",
    "node_help",
    "ros_value",
]


class ParameterError(ValueError):
    """A parameter value a node cannot start with (the message names the parameter and why)."""


RUNTIME_FIELD = {"runtime": True}


@dataclass
class NodeSettings:
    """The settings of the DDS nodes beside RunConfig and the algorithm config; each node declares the ones it
    uses. Fields marked runtime may change while a node runs; the others are fixed at start-up."""

    mode: str = chosen("lockstep", ("lockstep", "free"))
    """lockstep: the sim waits for the learner's ack of every transition (exact K updates per step, known
    policy version); free: every node runs at its own rate."""
    actor_id: str = "actor0"
    """Id of the sim/actor pair (Observation.actor_id, Transition.actor_id)."""
    pair: int = ranged(0, 0, 9999)
    """sim, actor: index of the sim/actor pair in a fleet; pair i > 0 uses /dac/pair<i>/observation and
    /dac/pair<i>/action, actor id actor<i> (unless actor_id is given) and seed + i * 15485863 (only pair 0's sim
    evaluates)."""
    run_id: str = ""
    """Shared id of the run (set by the launcher), logged by every node."""
    status_period: float = ranged(1.0, 0.0, low_open=True, **RUNTIME_FIELD)
    """Seconds between Status messages."""
    exit_on_done: bool = True
    """Exit when the run is finished (sim done; learner: all transitions and the final evaluation consumed)."""
    threads: int = ranged(0, 0, 1024)
    """torch threads (0: 1 on the sim and actor, torch's default on the learner)."""
    action_timeout: float = ranged(1.0, 0.0, low_open=True, **RUNTIME_FIELD)
    """sim: seconds without an Action before the Observation is re-sent."""
    ack_timeout: float = ranged(5.0, 0.0, low_open=True, **RUNTIME_FIELD)
    """sim, lockstep: seconds without a TrainerAck before the Transition is re-sent."""
    transition_readers: int = ranged(1, 1, 1000)
    """sim: readers of /dac/transitions matched before the first step (1: the learner; one more for a recorder or
    a test probe that must see every transition from seq 0)."""
    rate_hz: float = field(default=0.0, metadata=RUNTIME_FIELD)
    """sim, free-running: environment steps per second (0: as fast as the actor answers)."""
    replay_ratio: float = field(default=0.0, metadata=RUNTIME_FIELD)
    """learner, free-running: cap on updates per transition after warm-up (0: K)."""
    demo_count: int = 0
    """learner: demonstration transitions to collect from the stream (0: end marker or idle)."""
    demo_idle_timeout: float = field(default=5.0, metadata=RUNTIME_FIELD)
    """learner: the demonstration stream is complete after this many seconds without a new transition (0: wait
    for the end marker or demo_count)."""
    demo_marker_node: str = "bag_player"
    """learner: Status.node whose state 'done' ends the demonstration stream."""

    def __post_init__(self) -> None:
        validate(self)


RERUN = list(RERUN_PARAMS)
"""The Rerun parameters every node declares (rerun, rerun_dir, rerun_<RerunConfig field>)."""

RUNTIME = {f.name for f in dataclasses.fields(NodeSettings) if f.metadata.get("runtime")}
"""Parameters that may change while a node runs; the others are fixed at start-up."""


@dataclass(frozen=True)
class ParamSpec:
    """One declared parameter: its default, type annotation and field metadata (range, choices, check)."""

    default: Any
    annotation: Any
    metadata: Any
    doc: str

    def check(self, value: Any) -> Any:
        """`value` converted and checked; ValueError with the reason."""
        return check_value(value, self.annotation, self.metadata)


def _specs(cls: type, defaults: Any, names: dict[str, str] | None = None) -> dict[str, ParamSpec]:
    """ParamSpec per field of the dataclass `cls` (defaults from the instance `defaults`), keyed by the
    parameter name (`names`: parameter -> field; default: the field names)."""
    docs, types_ = field_docs(cls), field_types(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    names = names or {name: name for name in fields if name != "algo"}
    return {
        param: ParamSpec(getattr(defaults, key), types_[key], fields[key].metadata, docs.get(key, ""))
        for param, key in names.items()
    }


NODE_SPECS = _specs(NodeSettings, NodeSettings())
RERUN_SPECS = _specs(RerunConfig, RerunConfig(), RERUN_PARAMS)
RUN_SPECS = _specs(RunConfig, RunConfig())


def find_spec(name: str) -> ParamSpec | None:
    """The parameter `name` as a RunConfig, algorithm config, node or Rerun field (None if none has it)."""
    classes: list[type[RunConfig] | type[AlgoConfig]] = [RunConfig, *CONFIGS.values()]
    for cls in classes:
        fields = {f.name: f for f in dataclasses.fields(cls)}
        if name in fields and name != "algo":
            f = fields[name]
            default = f.default if f.default is not dataclasses.MISSING else None
            return ParamSpec(default, field_types(cls)[name], f.metadata, "")
    return NODE_SPECS.get(name) or RERUN_SPECS.get(name)


def coerce(name: str, value: Any, default: Any) -> Any:
    """`value` as the type of parameter `name` (its field's type, range, choices; an unknown name: the type of
    `default`, numbers >= 0), converted; ValueError with the reason otherwise."""
    spec = find_spec(name)
    if spec is None:
        if default is None:
            return value
        spec = ParamSpec(default, type(default) if not isinstance(default, tuple) else tuple[int, ...], {}, "")
    return spec.check(value)


def algo_specs(algorithm: str, task: str) -> dict[str, ParamSpec]:
    """The algorithm config's parameters with their defaults for `task` (Table 1's where the algorithm has them)."""
    default = config_for(algorithm, task)
    return _specs(type(default), default)


def node_specs(
    settings: list[str], task: str = RunConfig.task, algorithm: str = RunConfig.algorithm
) -> dict[str, ParamSpec]:
    """Every parameter a node with these NodeSettings names declares for (task, algorithm), in declaration
    order: RunConfig's fields, the algorithm config's, the settings, the Rerun options."""
    unknown = [s for s in settings if s not in NODE_SPECS and s not in RERUN_SPECS]
    if unknown:
        raise ValueError(f"{unknown} are not node settings; known: {sorted([*NODE_SPECS, *RERUN_SPECS])}")
    return {
        **RUN_SPECS,
        **algo_specs(algorithm, task),
        **{s: NODE_SPECS.get(s) or RERUN_SPECS[s] for s in settings},
        **{s: RERUN_SPECS[s] for s in RERUN},
    }


def known_names() -> dict[str, list[str]]:
    """Every parameter name any node of a run knows -> where it belongs ('run', an algorithm, 'node', 'rerun'):
    the names a launcher or a node accepts (one parameter set serves every node)."""
    names: dict[str, list[str]] = {n: ["run"] for n in RUN_SPECS}
    for algorithm, cls in CONFIGS.items():
        for f in dataclasses.fields(cls):
            names.setdefault(f.name, []).append(algorithm)
    for n in NODE_SPECS:
        names.setdefault(n, []).append("node")
    for n in RERUN_SPECS:
        names.setdefault(n, []).append("rerun")
    return names


ROS_BUILTIN = {"use_sim_time", "start_type_description_service"}
"""Parameters rclpy declares on every node (and qos_overrides.*): accepted, left to rclpy."""

_NUMBER = re.compile(r"[+-]?(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?|[+-]?(inf|nan)", re.IGNORECASE)


def ros_value(text: str) -> Any:
    """A `-p name:=value` text typed as rcl types it: YAML (bool, int, float, list, quoted string), and a
    number YAML leaves a string (1e-3) as a float."""
    import yaml

    try:
        value = yaml.safe_load(text)
    except yaml.YAMLError:
        return text
    if isinstance(value, str) and _NUMBER.fullmatch(value.strip()) and not text.strip().startswith(("'", '"')):
        return float(value)
    return "" if value is None and text.strip() in ("", "''", '""') else value


def check_parameters(values: dict[str, Any], where: str = "parameter") -> RunConfig:
    """The RunConfig of these parameter values (typed, as from `ros_value` or a params file), every name and
    value checked as a node checks it: an unknown name is refused with the known ones, a name of another
    algorithm's config with the algorithms that have it, a bad value with its field's reason. ValueError
    '<where> NAME: reason' otherwise. Node settings of any node are accepted (one set serves every node)."""
    known = known_names()
    values = {n: v for n, v in values.items() if n not in ROS_BUILTIN and not n.startswith("qos_overrides.")}
    for name in values:
        if name not in known:
            close = difflib.get_close_matches(name, known, n=3, cutoff=0.75)
            raise ParameterError(
                f"{where} {name}: unknown parameter"
                + (f" (did you mean {', '.join(close)}?)" if close else "")
                + f"; known: {', '.join(sorted(known))}"
            )
    task, algorithm = RunConfig.task, RunConfig.algorithm
    for name in ("task", "algorithm"):
        if name in values:
            try:
                checked = RUN_SPECS[name].check(values[name])
            except ValueError as e:
                raise ParameterError(f"{where} {name}: {e}") from None
            task, algorithm = (checked, algorithm) if name == "task" else (task, checked)
    specs = node_specs(list(NODE_SPECS), task, algorithm)
    typed: dict[str, Any] = {}
    for name, value in values.items():
        if name not in specs:
            raise ParameterError(
                f"{where} {name}: not a parameter of algorithm {algorithm} (a field of "
                f"{', '.join(known[name])}'s config)"
            )
        if value is None:
            continue
        try:
            typed[name] = specs[name].check(value)
        except ValueError as e:
            raise ParameterError(f"{where} {name}: {e}") from None
    algo_fields = algo_specs(algorithm, task)
    try:
        run = RunConfig(
            **{n: typed[n] for n in RUN_SPECS if n in typed}, algo={n: typed[n] for n in algo_fields if n in typed}
        )
        RerunConfig.from_params(typed)
    except ValueError as e:
        raise ParameterError(str(e)) from None
    return run


# ---- the ROS command line ------------------------------------------------------------------------------
ROS_FLAGS_WITH_VALUE = {
    "-p": "param",
    "--param": "param",
    "-r": "remap",
    "--remap": "remap",
    "--params-file": "params_file",
    "--log-level": "log",
    "--log-config-file": "log",
    "-e": "enclave",
    "--enclave": "enclave",
}
ROS_FLAGS = {
    "--disable-stdout-logs",
    "--enable-stdout-logs",
    "--disable-rosout-logs",
    "--enable-rosout-logs",
    "--disable-external-lib-logs",
    "--enable-external-lib-logs",
}
"""The rcl arguments a node accepts after --ros-args (rcl's own set; the node reads -p and --params-file)."""


@dataclass
class RosArgs:
    """A node's command line, as rcl reads it: -p values, params files, remaps; `help` for -h/--help."""

    params: dict[str, str] = field(default_factory=dict)
    params_files: list[str] = field(default_factory=list)
    remaps: dict[str, str] = field(default_factory=dict)
    help: bool = False

    def node_name(self, default: str) -> str:
        return self.remaps.get("__node", self.remaps.get("__name", default))


def parse_ros_args(argv: list[str], prog: str) -> RosArgs:
    """The node's arguments (without the program name); ValueError naming an unknown argument or flag and the
    known ones. Outside --ros-args only -h/--help are the node's own."""
    out, i, in_ros = RosArgs(), 0, False
    while i < len(argv):
        a = argv[i]
        if a == "--ros-args":
            in_ros = True
        elif a == "--" and in_ros:
            in_ros = False
        elif not in_ros:
            if a in ("-h", "--help"):
                out.help = True
            else:
                raise ValueError(
                    f"{prog}: unknown argument {a!r}; a node takes -h/--help and --ros-args "
                    f"[{' | '.join(sorted({*ROS_FLAGS_WITH_VALUE, *ROS_FLAGS}))}] ..."
                )
        elif a in ROS_FLAGS_WITH_VALUE:
            if i + 1 >= len(argv):
                raise ValueError(f"{prog}: {a} needs a value")
            value, kind = argv[i + 1], ROS_FLAGS_WITH_VALUE[a]
            i += 1
            if kind in ("param", "remap"):
                if ":=" not in value:
                    raise ValueError(f"{prog}: {a} {value!r}: expected name:=value")
                name, text = value.split(":=", 1)
                (out.params if kind == "param" else out.remaps)[name] = text
            elif kind == "params_file":
                out.params_files.append(value)
        elif a in ROS_FLAGS:
            pass
        elif a in ("-h", "--help"):
            out.help = True
        else:
            raise ValueError(
                f"{prog}: unknown ROS argument {a!r}; known after --ros-args: "
                f"{', '.join(sorted({*ROS_FLAGS_WITH_VALUE, *ROS_FLAGS}))}"
            )
        i += 1
    return out


def _matches(key: str, node: str) -> bool:
    """A params-file top-level key that applies to node `node` (rcl's wildcards: /**, **, /*, *)."""
    key = key.strip()
    if key in ("/**", "**", "/*", "*"):
        return True
    return key.lstrip("/") == node


def read_params_file(path: str, node: str) -> dict[str, Any]:
    """The parameters a ROS 2 params file gives node `node` (its own section and the wildcards, later keys
    winning); ValueError '<path>: reason' for a missing file or one rcl could not read."""
    import yaml

    p = Path(path)
    if not p.is_file():
        raise ValueError(f"params file {path}: no such file")
    try:
        data = yaml.safe_load(p.read_text())
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as e:
        reason = str(e).splitlines()[0] if str(e) else type(e).__name__
        raise ValueError(f"params file {path}: unreadable ({reason})") from None
    if not isinstance(data, dict):
        raise ValueError(f"params file {path}: expected a mapping of node names (e.g. '/**:') to 'ros__parameters:'")
    values: dict[str, Any] = {}
    for key, section in data.items():
        if not isinstance(section, dict) or "ros__parameters" not in section:
            raise ValueError(f"params file {path}: section {key!r} has no 'ros__parameters:' mapping")
        if _matches(str(key), node):
            params = section["ros__parameters"] or {}
            if not isinstance(params, dict):
                raise ValueError(f"params file {path}: {key}.ros__parameters is not a mapping")
            values.update(_flatten(params))
    return values


def _flatten(params: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in params.items():
        if isinstance(v, dict):
            out.update(_flatten(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def command_line_values(args: RosArgs, node: str) -> dict[str, Any]:
    """The typed parameter values of a node's command line: params files first, then -p (rcl's precedence)."""
    values: dict[str, Any] = {}
    for path in args.params_files:
        values.update(read_params_file(path, node))
    values.update({name: ros_value(text) for name, text in args.params.items()})
    return values


# ---- help ----------------------------------------------------------------------------------------------
def value_choices(name: str) -> tuple[str, ...] | None:
    """The values a field with a check function allows, where they are a list: task and algorithm."""
    from dac_ros.tasks import TASKS, TEST_TASKS

    return {"task": (*TASKS, *TEST_TASKS), "algorithm": tuple(CONFIGS)}.get(name)


_CONSTANTS = re.compile(r"\s*\((?:one of )?[A-Z][A-Z0-9_]{2,}(?:,? (?:or |and )?[A-Z][A-Z0-9_]{2,})*\)")


def public_doc(name: str, doc: str) -> str:
    """A field's docstring line for help text: without the names of Python constants ('(one of TASKS or
    TEST_TASKS)', '(CONFIGS)'), whose values the help lists instead."""
    doc = _CONSTANTS.sub("", doc).strip()
    for code, words in (
        ("config_for takes it from TASKS", "taken from Table 1"),
        ("TEST_TASKS", "the test tasks"),
        ("TASKS", "Table 1"),
        ("CONFIGS", "the algorithm configs"),
    ):
        doc = re.sub(rf"\b{code}\b", words, doc)
    if name == "task" and "Pendulum" not in doc:
        doc = doc.rstrip(".") + ": the paper's five tasks (Table 1), or a small test task."
    return doc


def describe_spec(spec: ParamSpec, name: str = "") -> str:
    """'float in (0.0, 1.0], default 0.0003' from the field's type and metadata."""
    annotation = spec.annotation
    kind = getattr(annotation, "__name__", str(annotation)).replace("typing.", "")
    if "tuple" in str(annotation):
        kind = "list of ints"
    allowed = ""
    meta = spec.metadata or {}
    choices = value_choices(name)
    if choices:
        allowed = f" one of {', '.join(choices)}"
    elif "choices" in meta:
        allowed = f" one of {', '.join(meta['choices'])}"
    elif "range" in meta:
        allowed = f" in {meta['range']}"
    elif annotation in (int, float):
        allowed = f" in {NONNEGATIVE}"
    elif "check" in meta:
        allowed = " (checked)"
    default = list(spec.default) if isinstance(spec.default, tuple) else spec.default
    return f"{kind}{allowed}, default {default!r}"


def node_help(
    prog: str, settings: list[str], task: str = RunConfig.task, algorithm: str = RunConfig.algorithm, summary: str = ""
) -> str:
    """The text of `<node> --help`: usage and every parameter the node declares, with type, range, default and
    description (the defaults for task and algorithm)."""
    specs = node_specs(settings, task, algorithm)
    groups = [
        ("Run (RunConfig, the same on every node)", list(RUN_SPECS)),
        (
            f"Algorithm {algorithm} on {task} (its config's fields; Table 1 defaults of the task)",
            list(algo_specs(algorithm, task)),
        ),
        ("This node's settings", [s for s in settings if s in NODE_SPECS]),
        ("Rerun", RERUN),
    ]
    lines = [f"usage: {prog} [-h] [--ros-args [-p NAME:=VALUE ...] [--params-file FILE] [-r __node:=NAME] ...]", ""]
    if summary:
        lines += [summary, ""]
    lines += [
        *textwrap.wrap(
            f"Parameters (-p NAME:=VALUE; the defaults shown are those of task:={task} "
            f"algorithm:={algorithm}: add -p task:=... -p algorithm:=... to --help for theirs). "
            "Names of another node's settings are accepted and ignored; any other unknown name is "
            "refused. (runtime): may change while the node runs.",
            110,
        ),
        "",
    ]
    for title, names in groups:
        lines.append(f"{title}:")
        for name in names:
            spec = specs[name]
            runtime = " (runtime)" if name in RUNTIME else ""
            lines.append(f"  {name}: {describe_spec(spec, name)}{runtime}")
            if spec.doc:
                lines += textwrap.wrap(
                    public_doc(name, spec.doc), 110, initial_indent="      ", subsequent_indent="      "
                )
        lines.append("")
    return "\n".join(lines).rstrip() + "\n"
