"""ROS parameters mapped onto the typed config dataclasses: every RunConfig field and every field of the
algorithm's config (with its Table 1 defaults for the task) becomes a parameter of the same name, plus the
node's own settings (NodeSettings) and the Rerun options (RerunConfig, as RERUN_PARAMS names). Types,
ranges and descriptions come from the dataclass fields (dac_ros.params). Values are checked on start-up
(ParameterError) and on every set-parameters request (rejected with a reason naming the parameter)."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.node import Node

from dac_ros.config import CONFIGS, RERUN_PARAMS, AlgoConfig, RerunConfig, RunConfig, config_for
from dac_ros.params import check_value, chosen, field_docs, field_types, ranged, validate

__all__ = ["NodeParameters", "NodeSettings", "ParameterError", "RERUN", "RUNTIME", "coerce", "field_docs"]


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
    return {param: ParamSpec(getattr(defaults, key), types_[key], fields[key].metadata, docs.get(key, ""))
            for param, key in names.items()}


NODE_SPECS = _specs(NodeSettings, NodeSettings())
RERUN_SPECS = _specs(RerunConfig, RerunConfig(), RERUN_PARAMS)


def find_spec(name: str) -> ParamSpec | None:
    """The parameter `name` as a RunConfig, algorithm config, node or Rerun field (None if none has it)."""
    for cls in (RunConfig, *CONFIGS.values()):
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


class NodeParameters:
    """The declared parameters of one node: `run` (RunConfig), `algo` (the algorithm config), `rerun`
    (RerunConfig, from the RERUN parameters), and every value by name (`params["mode"]`). Rejected changes
    go to `on_rejected(reason)`; accepted runtime changes to `on_change(name, value)`."""

    def __init__(self, node: Node, settings: list[str], on_rejected: Callable[[str], None] | None = None,
                 on_change: Callable[[str, Any], None] | None = None):
        self.node, self.on_rejected, self.on_change = node, on_rejected, on_change
        self.specs: dict[str, ParamSpec] = {}
        self.values: dict[str, Any] = {}
        run_specs = _specs(RunConfig, RunConfig())
        for name in ("task", "algorithm"):
            self._declare(name, run_specs[name])
        task, algorithm = self.values["task"], self.values["algorithm"]
        for name, spec in run_specs.items():
            if name not in self.values:
                self._declare(name, spec)
        algo_default = config_for(algorithm, task)
        algo_specs = _specs(type(algo_default), algo_default)
        self.algo_fields = list(algo_specs)
        for name, spec in algo_specs.items():
            self._declare(name, spec)
        for name in settings:
            if name not in NODE_SPECS and name not in RERUN_SPECS:
                raise ValueError(f"{name!r} is not a node setting; known: {sorted([*NODE_SPECS, *RERUN_SPECS])}")
            self._declare(name, NODE_SPECS.get(name) or RERUN_SPECS[name])
        try:
            self.run = RunConfig(**{name: self.values[name] for name in run_specs},
                                 algo={k: self.values[k] for k in self.algo_fields})
            self.algo: AlgoConfig = config_for(algorithm, task, self.run.algo)
            self.rerun = RerunConfig.from_params(self.values)
        except ValueError as e:
            raise ParameterError(str(e)) from None
        node.add_on_set_parameters_callback(self._on_set)

    @property
    def defaults(self) -> dict[str, Any]:
        """Parameter name -> its default."""
        return {name: spec.default for name, spec in self.specs.items()}

    def __getitem__(self, name: str) -> Any:
        return self.values[name]

    def _declare(self, name: str, spec: ParamSpec) -> None:
        self.specs[name] = spec
        default = spec.default
        ros_default = list(default) if isinstance(default, tuple) else default
        descriptor = ParameterDescriptor(description=spec.doc, dynamic_typing=True)
        value = self.node.declare_parameter(name, ros_default, descriptor).value
        if value is None:  # an optional parameter (default None) left unset
            self.values[name] = default
            return
        try:
            self.values[name] = spec.check(value)
        except ValueError as e:
            raise ParameterError(f"parameter {name}: {e}") from None

    def _on_set(self, params) -> SetParametersResult:
        accepted: dict[str, Any] = {}
        for p in params:
            if p.name not in self.specs:
                continue  # not ours (e.g. use_sim_time)
            try:
                value = self.specs[p.name].check(p.value)
            except ValueError as e:
                return self._reject(f"parameter {p.name}: {e}")
            if p.name not in RUNTIME and value != self.values[p.name]:
                return self._reject(f"parameter {p.name}: fixed while {self.node.get_name()} runs "
                                    f"(restart it with -p {p.name}:=...)")
            accepted[p.name] = value
        for name, value in accepted.items():
            changed = value != self.values[name]
            self.values[name] = value
            if changed and self.on_change is not None:
                self.on_change(name, value)
        return SetParametersResult(successful=True)

    def _reject(self, reason: str) -> SetParametersResult:
        if self.on_rejected is not None:
            self.on_rejected(reason)
        return SetParametersResult(successful=False, reason=reason)
