"""Checkpoints without pickle: tensors in one safetensors file, everything else as JSON beside them.

Layout of a checkpoint directory: `tensors.safetensors` (networks, optimiser moments, replay contents, RNG
states as uint8 tensors) and `state.json` (counters, configs, optimiser hyperparameters, numpy RNG)."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any, Protocol

import torch
from safetensors.torch import load_file, save_file

TENSORS, STATE = "tensors.safetensors", "state.json"


class CheckpointError(ValueError):
    """A checkpoint that cannot be restored into this run (missing, truncated, another architecture)."""


class OptimizerState(Protocol):
    """What optimizer_to_flat reads: an optimiser, or a stand-in with one seed's slice of its state."""

    def state_dict(self) -> dict[str, Any]: ...


def optimizer_to_flat(prefix: str, opt: OptimizerState) -> tuple[dict[str, torch.Tensor], dict]:
    sd = opt.state_dict()
    tensors, scalars = {}, {}
    for idx, st in sd["state"].items():
        for k, v in st.items():
            if torch.is_tensor(v):
                tensors[f"{prefix}.state.{idx}.{k}"] = v.detach().cpu().contiguous()
            else:
                scalars[f"{idx}.{k}"] = v
    return tensors, {"param_groups": sd["param_groups"], "scalars": scalars, "n_state": len(sd["state"])}


def optimizer_from_flat(prefix: str, opt: torch.optim.Optimizer, tensors: dict[str, torch.Tensor], meta: dict) -> None:
    state: dict[int, dict[str, Any]] = {}
    head = prefix + ".state."
    for key, v in tensors.items():
        if key.startswith(head):
            idx, name = key[len(head) :].split(".", 1)
            state.setdefault(int(idx), {})[name] = v.clone()  # never the caller's tensor (an in-memory copy)
    for key, v in meta["scalars"].items():
        idx, name = key.split(".", 1)
        state.setdefault(int(idx), {})[name] = v
    opt.load_state_dict({"state": state, "param_groups": meta["param_groups"]})


def checkpoint_exists(path: str | os.PathLike) -> bool:
    """Whether `path` holds a checkpoint. A save killed between its two renames leaves only `<path>.old`,
    the previous complete checkpoint: it is moved back into place first."""
    path = Path(path)
    old = path.with_name(path.name + ".old")
    if not path.exists() and (old / TENSORS).is_file() and (old / STATE).is_file():
        old.rename(path)
    return (path / TENSORS).is_file() and (path / STATE).is_file()


def save_checkpoint(path: str | os.PathLike, tensors: dict[str, torch.Tensor], state: dict) -> None:
    """Write atomically: into a temporary sibling directory, then rename over `path` (see checkpoint_exists)."""
    path = Path(path)
    checkpoint_exists(path)
    tmp = path.with_name(path.name + ".tmp")
    tmp.mkdir(parents=True, exist_ok=True)
    save_file({k: v.contiguous() for k, v in tensors.items()}, str(tmp / TENSORS))
    (tmp / STATE).write_text(json.dumps(state))
    if path.exists():
        old = path.with_name(path.name + ".old")
        if old.exists():
            _rmtree(old)
        path.rename(old)
        tmp.rename(path)
        _rmtree(old)
    else:
        tmp.rename(path)


def load_checkpoint(path: str | os.PathLike) -> tuple[dict[str, torch.Tensor], dict]:
    path = Path(path)
    if not checkpoint_exists(path):
        raise CheckpointError(f"{path}: not a checkpoint (needs {TENSORS} and {STATE})")
    try:
        tensors = load_file(str(path / TENSORS))
    except Exception as e:  # safetensors raises its own error types for truncated/corrupt files
        raise CheckpointError(f"{path / TENSORS}: unreadable ({e})") from None
    try:
        state = json.loads((path / STATE).read_text())
    except json.JSONDecodeError as e:
        raise CheckpointError(f"{path / STATE}: not JSON ({e})") from None
    return tensors, state


def _rmtree(p: Path) -> None:
    for child in p.iterdir():
        child.unlink()
    p.rmdir()
