"""The tasks: one `TaskSpec` per task (Table 1's row, Section 5.1's demonstrations, the shipped bag, the expert
that recorded it), the `TASKS` registry, and the YAML of the user's own tasks (docs/tasks.md). Below the
environments (`dac_ros.envs`) and the configs (`dac_ros.config`), which both import it; resolving a user task,
which builds its environment, is `config.user_task`.
"""

from __future__ import annotations

import dataclasses
import math
import os
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from dac_ros.fields import Range, check_value, convert, field_types


@dataclass(frozen=True)
class TaskSpec:
    """Everything the project knows of one task, in one record: Table 1's row and Section 5.1's demonstrations,
    the shipped bag, the expert that recorded it, Appendix D's on-policy rollout size. A new task is one entry of
    TASKS (or TEST_TASKS) plus its bag; the plots order tasks as TASKS lists them."""

    env_id: str
    """Gymnasium id (today's -v5 stands in for the paper's -v1)."""
    alpha: float
    """Table 1: extrinsic reward scale coefficient."""
    mu: float
    """Table 1: temperature of the support estimate (Eq. 15)."""
    M: float
    """Table 1: practical upper bound of the augmented reward."""
    batch_size: int
    """Table 1: samples per policy update."""
    demo_quality: float
    """Table 1: mean return of the demonstration trajectories."""
    demo_trajectories: int
    """Section 5.1: number of expert trajectories (240 for Humanoid, 25 otherwise)."""
    bag: str = ""
    """The shipped demonstration bag, relative to the repository root ('' where none is shipped)."""
    expert_steps: int = 300_000
    """Environment steps of the SAC expert that records the bag (dac_ros/experiments/experts.py)."""
    expert_hidden: tuple[int, ...] = (256, 256)
    """Hidden layers of that expert."""
    rollout_steps: int = 1000
    """Appendix D: state-action pairs per on-policy iteration (GAIL's batch, reduced from 50000 after Jeon et
    al. 2018); POfD and POfD+BC use the same."""


TASKS: dict[str, TaskSpec] = {
    "Hopper-v5": TaskSpec("Hopper-v5", 2.0, 100.0, 1.5, 256, 2648.0, 25, "bags/hopper", 400_000, (128, 128)),
    "HalfCheetah-v5": TaskSpec(
        "HalfCheetah-v5", 1.0, 10.0, 1.5, 256, 4478.0, 25, "bags/halfcheetah", 600_000, (128, 128)
    ),
    "Walker2d-v5": TaskSpec("Walker2d-v5", 0.5, 10.0, 1.5, 256, 2431.0, 25, "bags/walker2d", 600_000, (128, 128)),
    "Ant-v5": TaskSpec("Ant-v5", 0.5, 100.0, 1.5, 256, 1923.0, 25, "bags/ant", 800_000, (128, 128), 5000),
    "Humanoid-v5": TaskSpec(
        "Humanoid-v5", 0.5, 1.0, 1.5, 256, 4647.0, 240, "bags/humanoid", 1_500_000, (256, 256), 5000
    ),
}
"""The paper's five delayed tasks, in the order of its figures (and of this project's tables and plots)."""

# Small task for tests and smoke runs; not one of the paper's tasks (Table 1 values are Hopper's).
TEST_TASKS: dict[str, TaskSpec] = {
    "Pendulum-v1": TaskSpec("Pendulum-v1", 1.0, 10.0, 1.5, 256, -150.0, 10),
    "InvertedPendulum-v5": TaskSpec(
        "InvertedPendulum-v5", 1.0, 10.0, 1.5, 256, 1000.0, 10, expert_steps=20_000, expert_hidden=(64, 64)
    ),
}


# ---- tasks of the user's own (docs/tasks.md) ---------------------------------------------------------------

TABLE1_SIZES: dict[str, tuple[int, int]] = {
    "Hopper-v5": (11, 3),
    "HalfCheetah-v5": (17, 6),
    "Walker2d-v5": (17, 6),
    "Ant-v5": (105, 8),
    "Humanoid-v5": (348, 17),
}
"""(observation size, action size) of each TASKS row, for the nearest-row rule of user tasks (`nearest_row`;
tests/test_user_tasks.py checks them against the environments)."""
TASK_CONFIG_ENV = "DAC_TASK_CONFIG"
"""Environment variable naming the hyperparameter YAML of user tasks. `dac-train --task-config` and `dac-launch
task_config:=` set it (`set_task_config`), so the nodes a launcher starts read the same file. Unset: the
<module>.yaml beside the entry point's module, where there is one."""
TASK_FIELDS: tuple[str, ...] = tuple(f.name for f in dataclasses.fields(TaskSpec) if f.name != "env_id")
"""The TaskSpec fields a task YAML may set (env_id is the task itself)."""
TASK_CONFIG_KEYS: dict[str, str] = {
    "like": "the row (a TASKS or TEST_TASKS name) whose values fill the fields the YAML leaves out, instead of the "
    "nearest Table 1 row",
    "max_episode_steps": "episodes end (truncated) after this many steps; default: the environment's own time limit, "
    "else DEFAULT_EPISODE_STEPS",
    "env_kwargs": "keyword arguments of the entry point (or of gymnasium.make)",
}
"""The keys of a task YAML beyond TASK_FIELDS."""
DEFAULT_EPISODE_STEPS = 1000
"""A user task's episode limit where neither its environment nor its YAML sets one (the MuJoCo tasks' 1000)."""
_TASK_RANGES = {
    "alpha": Range(0.0),
    "mu": Range(0.0),
    "M": Range(0.0, low_open=True),
    "batch_size": Range(1),
    "demo_quality": Range(-math.inf),
    "demo_trajectories": Range(0),
    "expert_steps": Range(1),
    "rollout_steps": Range(1),
    "max_episode_steps": Range(1),
}
"""Allowed values of the number fields of a task YAML (the ranges of the DACConfig/AlgoConfig fields they feed)."""


@dataclass(frozen=True)
class UserTask:
    """A task of the user's own (`module:callable` or another Gymnasium id), resolved: its TaskSpec, the row that
    filled the fields its YAML leaves out, and why that row."""

    spec: TaskSpec
    row: str
    """The TASKS (or TEST_TASKS) name whose values fill the fields the YAML leaves out."""
    reason: str
    """'named by like:' or 'the nearest Table 1 row by observation/action size (...)'."""
    config: str
    """The YAML ('' where none)."""
    given: tuple[str, ...]
    """The TaskSpec fields the YAML sets."""
    obs_dim: int
    act_dim: int

    def describe(self) -> str:
        """The one line a program prints at start: where each hyperparameter comes from."""
        rest = [f for f in TASK_FIELDS if f not in self.given and f != "bag"]
        values = ", ".join(f"{f}={getattr(self.spec, f)}" for f in rest)
        source = (
            f"{', '.join(self.given)} from {self.config}; "
            if self.given
            else f"nothing from {self.config}; "
            if self.config
            else "no task YAML (--task-config, task_config:= or <module>.yaml beside the module); "
        )
        tail = f"the rest from {self.row}, {self.reason}: {values}" if rest else "nothing from a Table 1 row"
        return f"task {self.spec.env_id} (observation {self.obs_dim}, action {self.act_dim}): {source}{tail}"


def is_entry_point(name: str) -> bool:
    """True for 'package.module:callable' (dotted Python names on both sides of one ':')."""
    module, sep, attr = name.partition(":")
    return bool(sep) and all(part.isidentifier() for part in [*module.split("."), *attr.split(".")])


def is_user_task(name: str) -> bool:
    """A task of the user's own: not in TASKS or TEST_TASKS, and a `module:callable` (any name with a ':') or a
    registered Gymnasium id."""
    if name in TASKS or name in TEST_TASKS:
        return False
    if ":" in name:
        return True
    import gymnasium

    return name in gymnasium.registry


def set_task_config(path: str) -> None:
    """Use the YAML at `path` for the user tasks of this process and of the processes it starts
    ($DAC_TASK_CONFIG, made absolute); '' for the default (<module>.yaml beside the module)."""
    if path:
        os.environ[TASK_CONFIG_ENV] = str(Path(path).absolute())
    else:
        os.environ.pop(TASK_CONFIG_ENV, None)


def add_cwd_to_path() -> None:
    """Entry points are imported as Python imports (PYTHONPATH, installed packages), then from the current
    directory: it is appended to sys.path (console scripts do not have it there)."""
    cwd = os.getcwd()
    if cwd not in sys.path and "" not in sys.path:
        sys.path.append(cwd)


def task_config_path(name: str) -> Path | None:
    """The YAML of user task `name`: $DAC_TASK_CONFIG, else <module>.yaml beside an entry point's module (for a
    package, <package>/<package>.yaml) where that file exists, else None."""
    given = os.environ.get(TASK_CONFIG_ENV, "")
    if given:
        return Path(given)
    if not is_entry_point(name):
        return None
    import importlib.util

    module = name.partition(":")[0]
    add_cwd_to_path()
    try:
        found = importlib.util.find_spec(module)
    except Exception:  # not importable: the entry point's own check says why (dac_ros.envs.entry_point)
        return None
    if found is None or not found.origin or found.origin in ("built-in", "frozen"):
        return None
    sidecar = Path(found.origin).parent / f"{module.rsplit('.', 1)[-1]}.yaml"
    return sidecar if sidecar.is_file() else None


_TASK_CONFIGS: dict[tuple[str, int, int], dict[str, Any]] = {}


def read_task_config(path: Path) -> dict[str, Any]:
    """The checked values of a task YAML: TaskSpec fields (TASK_FIELDS) and TASK_CONFIG_KEYS. ValueError
    'task config <path>: ...' naming the field for an unknown or malformed one, or saying why the file is unreadable."""
    where = f"task config {path}"
    try:
        stat = path.stat()
        key = (str(path.absolute()), stat.st_mtime_ns, stat.st_size)
        if key in _TASK_CONFIGS:
            return dict(_TASK_CONFIGS[key])
        text = path.read_text()
    except FileNotFoundError:
        raise ValueError(f"{where}: no such file") from None
    except (OSError, UnicodeDecodeError) as e:
        raise ValueError(f"{where}: cannot read it ({e})") from None
    import yaml

    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as e:
        raise ValueError(f"{where}: not valid YAML ({' '.join(str(e).split())})") from None
    data = {} if data is None else data
    if not isinstance(data, dict):
        raise ValueError(f"{where}: expected a mapping of field: value, got a {type(data).__name__}")
    types_, values = field_types(TaskSpec), {}
    for name, value in data.items():
        try:
            if name == "like":
                if value not in TASKS and value not in TEST_TASKS:
                    raise ValueError(f"{value!r} is not one of {', '.join([*TASKS, *TEST_TASKS])}")
            elif name == "env_kwargs":
                value = convert(value, dict)
                if not all(isinstance(k, str) and k.isidentifier() for k in value):
                    raise ValueError(f"{sorted(map(str, value))} are not all keyword names")
            elif name in TASK_FIELDS or name == "max_episode_steps":
                annotation = int if name == "max_episode_steps" else types_[name]
                value = check_value(value, annotation, {"range": _TASK_RANGES[name]} if name in _TASK_RANGES else {})
            else:
                hint = " (the task itself: task:= or --task)" if name == "env_id" else ""
                raise ValueError(f"unknown field{hint}; fields: {', '.join([*TASK_FIELDS, *TASK_CONFIG_KEYS])}")
        except ValueError as e:
            raise ValueError(f"{where}: field {name!r}: {e}") from None
        values[name] = value
    _TASK_CONFIGS[key] = values
    return dict(values)


def task_settings(name: str) -> dict[str, Any]:
    """The checked YAML values of user task `name` ({} where it has no YAML)."""
    path = task_config_path(name)
    return read_task_config(path) if path is not None else {}


def nearest_row(obs_dim: int, act_dim: int) -> str:
    """The Table 1 row (TASKS) nearest to these sizes: the least |ln(obs_dim / obs_row)| + |ln(act_dim / act_row)|
    over TABLE1_SIZES; a tie goes to the row listed first (Table 1's order)."""
    o, a = max(obs_dim, 1), max(act_dim, 1)
    return min(
        TABLE1_SIZES, key=lambda t: abs(math.log(o / TABLE1_SIZES[t][0])) + abs(math.log(a / TABLE1_SIZES[t][1]))
    )


def unknown_task(name: str) -> ValueError:
    """The error for a task name that is neither a TASKS/TEST_TASKS entry nor a user task."""
    known = ", ".join([*TASKS, *TEST_TASKS])
    return ValueError(
        f"unknown task {name!r}; known tasks: {known}; or another Gymnasium id, or an entry point "
        f"module:callable (docs/tasks.md)"
    )
