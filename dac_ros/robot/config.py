"""The robot bridge's YAML (docs/robot.md, "The YAML"): its schema as dataclasses, and `load_config`, which
refuses a missing, extra or bad field with one line naming it (`RobotConfigError`, a ValueError).

    task: InvertedPendulum-v5          # the task whose observation and action sizes the policy has
    rate_hz: 50                        # the control rate (a wall-clock timer)
    tick_on: /joint_states             # optional: a step on each message of this observation topic instead
    observation:
      max_age: 0.1                     # s; an older observation skips the step (counted)
      sources:                         # assembled in this order
        - {type: joint_state, topic: /joint_states, field: position, joints: [slider, hinge]}
        - {type: joint_state, topic: /joint_states, field: velocity, joints: [slider, hinge]}
    action:
      controller: effort_controller    # std_msgs/Float64MultiArray on /effort_controller/commands
      joints: [slider]
      lower: [-3.0]
      upper: [3.0]
      max_rate: [150.0]                # units per second (optional)
      hold: zero                       # or last: what the robot gets when the answer is late, ...
    reward: {topic: /standin/reward}   # std_msgs/Float64, or {function: my_pkg.my_module:reward}
    episode:
      max_steps: 1000                  # the time limit (truncated)
      termination: dac_ros.robot.tasks:inverted_pendulum_terminated   # or end_topic: (std_msgs/Bool)
      reset_service: /standin/reset    # std_srvs/Trigger; leave out for a continuing task
    safety: {estop_topic: /estop, learner_timeout: 3.0}
    standin: true                      # dac-launch robot:= also starts the stand-in robot
"""

from __future__ import annotations

import importlib
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

SOURCE_SIZES = {"pose": 7, "twist": 6, "imu": 10}
"""Values a source of these types gives: PoseStamped position xyz + orientation xyzw; TwistStamped linear xyz +
angular xyz; Imu orientation xyzw + angular velocity xyz + linear acceleration xyz."""
SOURCE_TYPES = ("joint_state", "float64_array", "pose", "twist", "imu")
JOINT_FIELDS = ("position", "velocity", "effort")
INTERFACES = ("forward_command", "joint_trajectory")
HOLDS = ("zero", "last")


class RobotConfigError(ValueError):
    """One line: `robot config <path>: <field>: <what is wrong>`."""


@dataclass(frozen=True)
class Source:
    """One part of the observation, in the declared order."""

    type: str
    topic: str
    field: str = ""
    """joint_state: position, velocity or effort."""
    joints: tuple[str, ...] = ()
    """joint_state: the joint names, in order."""
    size: int = 0
    """Values this source gives (float64_array: declared; the others: from the type)."""
    clip: tuple[float, float] | None = None

    @property
    def width(self) -> int:
        return len(self.joints) if self.type == "joint_state" else self.size


@dataclass(frozen=True)
class ObservationConfig:
    sources: tuple[Source, ...]
    max_age: float

    @property
    def size(self) -> int:
        return sum(s.width for s in self.sources)

    @property
    def topics(self) -> dict[str, str]:
        """topic -> source type (one type per topic)."""
        return {s.topic: s.type for s in self.sources}


@dataclass(frozen=True)
class ActionConfig:
    controller: str
    joints: tuple[str, ...]
    lower: tuple[float, ...]
    upper: tuple[float, ...]
    max_rate: tuple[float, ...] | None
    """Units per second per joint (None: no rate limit)."""
    hold: str
    deadline: float
    """Seconds after the tick the actor has to answer; later, the hold command goes out."""
    interface: str = "forward_command"

    @property
    def topic(self) -> str:
        suffix = "commands" if self.interface == "forward_command" else "joint_trajectory"
        return f"/{self.controller.strip('/')}/{suffix}"


@dataclass(frozen=True)
class RewardConfig:
    topic: str = ""
    function: Callable[..., float] | None = None
    """`fn(obs, action, next_obs) -> float`."""
    function_name: str = ""
    delay: int | None = None
    """The delayed-reward window (None: the run's reward_delay parameter; 1: the reward as it comes)."""


@dataclass(frozen=True)
class EpisodeConfig:
    max_steps: int
    end_topic: str = ""
    termination: Callable[..., bool] | None = None
    """`fn(next_obs) -> bool`."""
    termination_name: str = ""
    reset_service: str = ""
    reset_timeout: float = 5.0


@dataclass(frozen=True)
class SafetyConfig:
    estop_topic: str = ""
    learner_timeout: float = 3.0


@dataclass(frozen=True)
class StandinConfig:
    rate_hz: float
    seed: int = 0


@dataclass(frozen=True)
class RobotConfig:
    task: str
    rate_hz: float
    observation: ObservationConfig
    action: ActionConfig
    reward: RewardConfig
    episode: EpisodeConfig
    safety: SafetyConfig = field(default_factory=SafetyConfig)
    standin: StandinConfig | None = None
    path: str = ""
    tick_on: str = ""
    """An observation topic whose every message starts a step, so that the robot's own clock paces the bridge
    (its messages and the bridge's steps stay in phase); the timer at rate_hz then only steps when that topic
    has been silent for more than 1.5 periods, to hold and count stale steps. '': the timer."""

    @property
    def period(self) -> float:
        return 1.0 / self.rate_hz


# ---- the checks -------------------------------------------------------------------------------------------
class _Fields:
    """The fields of one mapping of the YAML: each read once (required or with a default), the rest extra."""

    def __init__(self, fail: Callable[[str, str], None], where: str, data: Any, required: bool = True):
        self.fail, self.where = fail, where
        if data is None and not required:
            data = {}
        if not isinstance(data, dict):
            fail(where or "(top level)", f"expected a mapping, got {_show(data)}")
        self.data = data
        self.read: set[str] = set()

    def name(self, key: str) -> str:
        return f"{self.where}.{key}" if self.where else key

    def get(self, key: str, default: Any = ..., check: Callable[[str, Any], Any] | None = None) -> Any:
        self.read.add(key)
        if key not in self.data or self.data[key] is None:
            if default is ...:
                self.fail(self.name(key), "missing field")
            return default
        return check(self.name(key), self.data[key]) if check else self.data[key]

    def done(self) -> None:
        extra = [k for k in self.data if k not in self.read]
        if extra:
            self.fail(self.name(str(extra[0])), f"unknown field (known here: {', '.join(sorted(self.read))})")


def _show(v: Any) -> str:
    text = repr(v)
    return text if len(text) <= 60 else text[:57] + "..."


def load_config(path: str | Path, check_task: bool = True) -> RobotConfig:
    """The bridge's YAML at `path`, checked (with `check_task`, also against the task's sizes)."""
    import yaml

    p = Path(path)
    where = f"robot config {path}"
    if not p.is_file():
        raise RobotConfigError(f"{where}: no such file")
    try:
        data = yaml.safe_load(p.read_text())
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as e:
        reason = str(e).replace("\n", " ").strip() or type(e).__name__
        raise RobotConfigError(f"{where}: not readable YAML ({reason[:200]})") from None
    return parse_config(data, str(path), check_task)


def parse_config(data: Any, path: str = "<yaml>", check_task: bool = True) -> RobotConfig:
    """The checked config from the YAML's data (what `yaml.safe_load` gives)."""

    def fail(name: str, what: str) -> None:
        raise RobotConfigError(f"robot config {path}: {name}: {what}")

    def number(lo: float = 0.0, strict: bool = True) -> Callable[[str, Any], float]:
        def check(name: str, v: Any) -> float:
            if (
                isinstance(v, bool)
                or not isinstance(v, int | float)
                or not math.isfinite(v)
                or (v <= lo if strict else v < lo)
            ):
                fail(name, f"expected a finite number {'>' if strict else '>='} {lo:g}, got {_show(v)}")
            return float(v)

        return check

    def integer(lo: int) -> Callable[[str, Any], int]:
        def check(name: str, v: Any) -> int:
            if isinstance(v, bool) or not isinstance(v, int) or v < lo:
                fail(name, f"expected an integer >= {lo}, got {_show(v)}")
            return int(v)

        return check

    def text(name: str, v: Any) -> str:
        if not isinstance(v, str) or not v.strip():
            fail(name, f"expected a non-empty string, got {_show(v)}")
        return v.strip()

    def topic(name: str, v: Any) -> str:
        v = text(name, v)
        if not v.startswith("/") or any(c.isspace() for c in v):
            fail(name, f"expected an absolute ROS name such as /joint_states, got {_show(v)}")
        return v

    def names(name: str, v: Any) -> tuple[str, ...]:
        if not isinstance(v, list) or not v or not all(isinstance(x, str) and x.strip() for x in v):
            fail(name, f"expected a non-empty list of names, got {_show(v)}")
        if len(set(v)) != len(v):
            fail(name, f"{next(x for x in v if v.count(x) > 1)!r} is listed twice")
        return tuple(x.strip() for x in v)

    def numbers(n: int, lo: float | None = None) -> Callable[[str, Any], tuple[float, ...]]:
        def check(name: str, v: Any) -> tuple[float, ...]:
            if (
                not isinstance(v, list)
                or len(v) != n
                or not all(isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x) for x in v)
            ):
                fail(name, f"expected a list of {n} finite numbers (one per joint), got {_show(v)}")
            if lo is not None and any(x <= lo for x in v):
                fail(name, f"expected every value > {lo:g}, got {_show(v)}")
            return tuple(float(x) for x in v)

        return check

    def choice(options: tuple[str, ...]) -> Callable[[str, Any], str]:
        def check(name: str, v: Any) -> str:
            if v not in options:
                fail(name, f"expected one of {', '.join(options)}, got {_show(v)}")
            return v

        return check

    def function(name: str, v: Any) -> tuple[str, Callable]:
        v = text(name, v)
        module, _, attr = v.partition(":")
        if not module or not attr:
            fail(name, f"expected module:function, got {_show(v)}")
        try:
            fn = getattr(importlib.import_module(module), attr)
        except ImportError as e:
            fail(name, f"cannot import {module!r} ({type(e).__name__}: {e})")
        except AttributeError:
            fail(name, f"module {module!r} has no {attr!r}")
        if not callable(fn):
            fail(name, f"{v!r} is not callable")
        return v, fn

    top = _Fields(fail, "", data)
    task = top.get("task", check=text)
    rate_hz = top.get("rate_hz", 50.0, number())
    period = 1.0 / rate_hz

    obs = _Fields(fail, "observation", top.get("observation"))
    max_age = obs.get("max_age", 2 * period, number())
    raw_sources = obs.get("sources")
    if not isinstance(raw_sources, list) or not raw_sources:
        fail("observation.sources", f"expected a non-empty list of sources, got {_show(raw_sources)}")
    sources = []
    topic_types: dict[str, str] = {}
    for i, raw in enumerate(raw_sources):
        s = _Fields(fail, f"observation.sources[{i}]", raw)
        kind = s.get("type", check=choice(SOURCE_TYPES))
        name = s.get("topic", check=topic)
        if topic_types.setdefault(name, kind) != kind:
            fail(f"observation.sources[{i}].topic", f"{name} is also a {topic_types[name]} source (one type per topic)")
        clip = s.get("clip", None, numbers(2))
        if clip is not None and clip[0] >= clip[1]:
            fail(f"observation.sources[{i}].clip", f"expected [low, high] with low < high, got {list(clip)}")
        if kind == "joint_state":
            src = Source(
                kind, name, s.get("field", check=choice(JOINT_FIELDS)), s.get("joints", check=names), clip=clip
            )
        elif kind == "float64_array":
            src = Source(kind, name, size=s.get("size", check=integer(1)), clip=clip)
        else:
            src = Source(kind, name, size=SOURCE_SIZES[kind], clip=clip)
        s.done()
        sources.append(src)
    obs.done()
    observation = ObservationConfig(tuple(sources), max_age)
    tick_on = top.get("tick_on", "", topic)
    if tick_on and tick_on not in observation.topics:
        fail("tick_on", f"{tick_on!r} is not one of the observation's topics ({', '.join(observation.topics)})")

    act = _Fields(fail, "action", top.get("action"))
    controller = act.get("controller", check=text)
    joints = act.get("joints", check=names)
    n = len(joints)
    lower = act.get("lower", check=numbers(n))
    upper = act.get("upper", check=numbers(n))
    bad = next((i for i in range(n) if lower[i] >= upper[i]), None)
    if bad is not None:
        fail("action.lower", f"joint {joints[bad]!r}: lower {lower[bad]:g} is not below upper {upper[bad]:g}")
    max_rate = act.get("max_rate", None, numbers(n, lo=0.0))
    hold = act.get("hold", "zero", choice(HOLDS))
    deadline = act.get("deadline", period / 2, number())
    if deadline >= period:
        fail("action.deadline", f"{deadline:g} s is not shorter than the control period {period:g} s")
    interface = act.get("interface", "forward_command", choice(INTERFACES))
    if hold == "zero" and any(lo > 0 or hi < 0 for lo, hi in zip(lower, upper, strict=True)):
        fail("action.hold", "zero is outside the limits of a joint; hold: last, or limits around 0")
    act.done()
    action = ActionConfig(controller, joints, lower, upper, max_rate, hold, deadline, interface)

    rew = _Fields(fail, "reward", top.get("reward"))
    reward_topic = rew.get("topic", "", topic)
    fn_name, fn = rew.get("function", ("", None), function)
    if bool(reward_topic) == bool(fn_name):
        fail("reward", "expected exactly one of topic (std_msgs/Float64) and function (module:function)")
    delay = rew.get("delay", None, integer(1))
    rew.done()
    reward = RewardConfig(reward_topic, fn, fn_name, delay)

    ep = _Fields(fail, "episode", top.get("episode"))
    max_steps = ep.get("max_steps", check=integer(1))
    end_topic = ep.get("end_topic", "", topic)
    term_name, term = ep.get("termination", ("", None), function)
    if end_topic and term_name:
        fail("episode", "expected at most one of end_topic (std_msgs/Bool) and termination (module:function)")
    reset_service = ep.get("reset_service", "", topic)
    reset_timeout = ep.get("reset_timeout", 5.0, number())
    ep.done()
    episode = EpisodeConfig(max_steps, end_topic, term, term_name, reset_service, reset_timeout)

    saf = _Fields(fail, "safety", top.get("safety", None), required=False)
    safety = SafetyConfig(saf.get("estop_topic", "", topic), saf.get("learner_timeout", 3.0, number()))
    saf.done()

    raw_standin = top.get("standin", False)
    standin = None
    if raw_standin is True:
        standin = StandinConfig(rate_hz)
    elif isinstance(raw_standin, dict):
        st = _Fields(fail, "standin", raw_standin)
        standin = StandinConfig(st.get("rate_hz", rate_hz, number()), st.get("seed", 0, integer(0)))
        st.done()
    elif raw_standin is not False:
        fail("standin", f"expected true, false or a mapping (rate_hz, seed), got {_show(raw_standin)}")
    top.done()

    cfg = RobotConfig(task, rate_hz, observation, action, reward, episode, safety, standin, path, tick_on)
    if check_task:
        check_task_sizes(cfg, fail)
    return cfg


def check_task_sizes(cfg: RobotConfig, fail: Callable[[str, str], None]) -> None:
    """The observation and the commands have the sizes of the task's policy."""
    from dac_ros.envs import env_spec

    try:
        spec = env_spec(cfg.task)
    except ValueError as e:
        fail("task", str(e).splitlines()[0])
    if cfg.observation.size != spec.obs_dim:
        parts = " + ".join(
            f"{s.width} ({s.type} {s.topic}{' ' + s.field if s.field else ''})" for s in cfg.observation.sources
        )
        fail(
            "observation.sources",
            f"give {cfg.observation.size} values ({parts}); {cfg.task} observations have {spec.obs_dim}",
        )
    if len(cfg.action.joints) != spec.act_dim:
        fail("action.joints", f"{len(cfg.action.joints)} joints; {cfg.task} actions have {spec.act_dim} values")
