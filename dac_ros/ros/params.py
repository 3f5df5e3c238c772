"""ROS parameters mapped onto the typed config dataclasses: every RunConfig field and every field of the
algorithm's config (with its Table 1 defaults for the task) becomes a parameter of the same name, plus the
node's own settings (NodeSettings) and the Rerun options (RerunConfig, as RERUN_PARAMS names). Types,
ranges and descriptions come from the dataclass fields (dac_ros.fields). Values are checked on start-up
(ParameterError) and on every set-parameters request (rejected with a reason naming the parameter)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.node import Node

from dac_ros.config import AlgoConfig, RerunConfig, RunConfig, config_for
from dac_ros.fields import field_docs
from dac_ros.ros.schema import (  # the rclpy-free schema (re-exported: the names this module always had)
    NODE_SPECS,
    RERUN,
    RERUN_SPECS,
    RUNTIME,
    NodeSettings,
    ParameterError,
    ParamSpec,
    _specs,
    coerce,
    find_spec,
)

__all__ = [
    "NODE_SPECS",
    "NodeParameters",
    "NodeSettings",
    "ParamSpec",
    "ParameterError",
    "RERUN",
    "RERUN_SPECS",
    "RUNTIME",
    "coerce",
    "field_docs",
    "find_spec",
]


class NodeParameters:
    """The declared parameters of one node: `run` (RunConfig), `algo` (the algorithm config), `rerun`
    (RerunConfig, from the RERUN parameters), and every value by name (`params["mode"]`). Rejected changes
    go to `on_rejected(reason)`; accepted runtime changes to `on_change(name, value)`."""

    def __init__(
        self,
        node: Node,
        settings: list[str],
        on_rejected: Callable[[str], None] | None = None,
        on_change: Callable[[str, Any], None] | None = None,
    ):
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
            self.run = RunConfig(
                **{name: self.values[name] for name in run_specs}, algo={k: self.values[k] for k in self.algo_fields}
            )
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
                return self._reject(
                    f"parameter {p.name}: fixed while {self.node.get_name()} runs (restart it with -p {p.name}:=...)"
                )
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
