"""Checks that cost a second and save minutes: made before anything expensive starts (a compile, the support
estimate's fit, a DDS participant, a node). The launcher makes them before it starts a node, each node before
rclpy starts (`dac_ros.ros.node_main.main`), `dac-train` before it builds its trainer:

- the task and every parameter (`dac_ros.ros.schema.check_parameters`);
- the demonstrations (`demos:=` or the launcher's `bag:=`): opened and read in full, schema, task and
  dimensions checked (`dac_ros.run.demos.load_demonstrations`: the learner's own reader; under a second for every
  shipped bag);
- each output folder: created, writable (a probe file written and removed), and with free space for a
  checkpoint (`checkpoint_bytes`: an estimate from the replay capacity, the networks and their Adam moments).

Each failure is a ValueError whose message is the one line to print (what, where and why)."""

from __future__ import annotations

import os
import shutil
import uuid
from pathlib import Path
from typing import Any

from dac_ros.config import RunConfig, config_for

MARGIN = 1.5
"""Free space demanded over the checkpoint estimate (the estimate leaves out small files and the JSON state)."""
MIN_FREE = 64 * 2**20
"""Free space demanded at least: results, statistics, logs and the Rerun parts of a short run."""


def check_demos(path: str, task: str, trajectories: int = 0, source: str = "demos:=") -> tuple[str, int]:
    """('PATH: N transitions, M trajectories of TASK (...)', N); ValueError '<source>PATH: reason' with the
    reader's one-line reason (missing, not a bag, truncated, wrong schema, another task, other dimensions)."""
    from dac_ros.envs import env_spec
    from dac_ros.run.demos import DemonstrationError, load_demonstrations

    spec = env_spec(task)
    try:
        demos = load_demonstrations(path, spec.obs_dim, spec.act_dim, trajectories=trajectories, task=task)
    except DemonstrationError as e:
        text = str(e)
        raise ValueError(f"{source}{text if text.startswith(str(path)) else f'{path}: {text}'}") from None
    except (OSError, ValueError) as e:  # anything the reader did not name: still one line
        raise ValueError(f"{source}{path}: unreadable ({type(e).__name__}: {e})") from None
    return (
        f"{path}: {len(demos.obs)} transitions, {len(set(demos.episode_ids.tolist()))} trajectories of "
        f"{task} (obs {spec.obs_dim}, action {spec.act_dim})",
        len(demos.obs),
    )


def _mlp_params(sizes: list[int]) -> int:
    return sum(a * b + b for a, b in zip(sizes, sizes[1:]))


def checkpoint_bytes(run: RunConfig, obs_dim: int, act_dim: int, demo_transitions: int = 0) -> int:
    """An estimate of the learner's checkpoint at the end of `run`: its replay (float32 obs, next obs, action,
    reward, done; DDPGfD's n-step copies as well) at min(total_steps, replay_size) transitions plus the
    demonstrations, and ten networks of the config's sizes with two Adam moments each."""
    cfg = config_for(run.algorithm, run.task, run.algo)
    per_transition = 4 * (2 * obs_dim + act_dim + 2)
    if hasattr(cfg, "n_step"):
        per_transition += 4 * (obs_dim + 3)
    capacity = getattr(cfg, "replay_size", 0) or getattr(cfg, "rollout_steps", 0)
    stored = min(run.total_steps, capacity) if getattr(cfg, "replay_size", 0) else capacity
    hidden = list(getattr(cfg, "hidden", (256, 256)))
    nets = 10 * _mlp_params([obs_dim + act_dim, *hidden, 2 * act_dim])
    return per_transition * (stored + demo_transitions) + 4 * 3 * nets


def _existing_parent(path: Path) -> Path:
    p = path.absolute()
    while not p.exists() and p != p.parent:
        p = p.parent
    return p


def check_folder(folder: str | Path, what: str, need_bytes: int = 0) -> None:
    """`folder` created if need be, writable (a probe file written and removed) and with `need_bytes` (at least
    MIN_FREE) free; ValueError '<what> FOLDER: reason' otherwise. Creates only what a run would create."""
    folder = Path(folder)
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise ValueError(
            f"{what} {folder}: cannot create the folder ({e.strerror or e}; under {_existing_parent(folder)})"
        ) from None
    if not folder.is_dir():
        raise ValueError(f"{what} {folder}: not a folder")
    probe = folder / f".dac_write_probe_{os.getpid()}_{uuid.uuid4().hex[:8]}"
    try:
        probe.write_bytes(b"dac")
        probe.unlink()
    except OSError as e:
        raise ValueError(f"{what} {folder}: not writable ({e.strerror or e})") from None
    need = max(int(need_bytes * MARGIN), MIN_FREE)
    free = shutil.disk_usage(folder).free
    if free < need:
        raise ValueError(
            f"{what} {folder}: {free / 2**20:.0f} MiB free, a checkpoint of this run needs about "
            f"{need / 2**20:.0f} MiB (replay of min(total_steps, replay_size) transitions, networks, "
            "Adam moments); free space or choose another folder"
        )


def output_folders(params: dict[str, Any]) -> dict[str, Path]:
    """What a learner or sim with these parameter values writes into: 'checkpoint_dir', and the folders of
    'results' and 'train_stats' (those given)."""
    folders: dict[str, Path] = {}
    if params.get("checkpoint_dir"):
        folders["checkpoint_dir"] = Path(str(params["checkpoint_dir"]))
    for name in ("results", "train_stats"):
        if params.get(name):
            folders[name] = Path(str(params[name])).parent
    return folders


def check_outputs(run: RunConfig, params: dict[str, Any], demo_transitions: int = 0) -> None:
    """Every output folder of the run (output_folders) writable; the checkpoint folder with free space for
    checkpoint_bytes. ValueError naming the parameter and the folder otherwise."""
    from dac_ros.envs import env_spec

    spec = env_spec(run.task)
    for name, folder in output_folders(params).items():
        need = checkpoint_bytes(run, spec.obs_dim, spec.act_dim, demo_transitions) if name == "checkpoint_dir" else 0
        check_folder(folder, name, need)
