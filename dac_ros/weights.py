"""Policy weights as plain float32 arrays with a JSON layout: what crosses DDS and what another party may
hand us. No pickle: a blob is only ever read as numbers, and checked against the receiving network."""

from __future__ import annotations

import json
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn


class WeightsError(ValueError):
    """A weight blob that does not fit the receiving policy (architecture, task, size, values).

    `kind`: "task" (does not fit), "duplicate" (not newer than the held weights) or "peer" (not of this
    run, or a version or incarnation outside a plausible window)."""

    def __init__(self, message: str, kind: str = "task"):
        super().__init__(message)
        self.kind = kind


@dataclass
class PolicyWeights:
    """Versioned policy weights (the library twin of dac_msgs/PolicyWeights)."""

    version: int
    algorithm: str
    task: str
    obs_dim: int
    act_dim: int
    layout: str
    """JSON: {"arch": {...}, "tensors": [{"name", "shape"}, ...]} in data order."""
    data: np.ndarray
    """float32, all tensors flattened in layout order."""
    update_step: int = 0
    run_id: str = ""
    """Run of the learner that produced them ("" in process)."""
    incarnation: int = 0
    """Learner start (ms since the epoch; 0 in process): a restarted learner's weights replace older ones."""


def pack_module(module: nn.Module, arch: dict) -> tuple[str, np.ndarray]:
    """Flatten every parameter and buffer of `module` into (layout JSON, float32 array)."""
    tensors = []
    chunks = []
    for name, t in module.state_dict().items():
        tensors.append({"name": name, "shape": list(t.shape)})
        chunks.append(t.detach().to("cpu", torch.float32).reshape(-1))
    data = torch.cat(chunks).numpy() if chunks else np.zeros(0, np.float32)
    return json.dumps({"arch": arch, "tensors": tensors}, sort_keys=True), data


def unpack_into(module: nn.Module, arch: dict, layout: str, data: np.ndarray, where: str = "weights") -> None:
    """Load (layout, data) into `module`, refusing anything that is not exactly its architecture.

    Raises WeightsError naming `where` and what differs; `module` is unchanged on error. A layout already
    checked against this module's tensors (names and shapes) is not parsed again: a learner sends the same
    layout with every version, and the in-process actor loads one after every update."""
    own = module.state_dict()
    signature = tuple((k, tuple(v.shape)) for k, v in own.items())
    key = (layout, json.dumps(arch, sort_keys=True), signature)
    if getattr(module, "_unpack_checked", None) != key:
        _check_layout(own, arch, layout, where)
        module._unpack_checked = key  # type: ignore[assignment]
    data = np.asarray(data, dtype=np.float32).reshape(-1)
    expected = sum(v.numel() for v in own.values())
    if data.size != expected:
        raise WeightsError(f"{where}: {data.size} floats, this policy has {expected}")
    if not np.isfinite(data).all():
        bad = int(np.flatnonzero(~np.isfinite(data))[0])
        raise WeightsError(f"{where}: non-finite value at flat index {bad}")
    flat = torch.from_numpy(data if data.flags.writeable else data.copy())  # read only here; torch wants writable
    offset = 0
    with torch.no_grad():  # what load_state_dict does per tensor (copy_), once every check has passed
        for v in own.values():
            n = v.numel()
            v.copy_(flat[offset : offset + n].view(v.shape))
            offset += n


def _check_layout(own: dict[str, torch.Tensor], arch: dict, layout: str, where: str) -> None:
    """WeightsError naming `where` unless `layout` is JSON of `arch` with exactly the names and shapes of `own`."""
    try:
        spec = json.loads(layout)
    except json.JSONDecodeError as e:
        raise WeightsError(f"{where}: layout is not JSON ({e})") from None
    if not isinstance(spec, dict):
        raise WeightsError(f"{where}: layout is not a JSON object")
    if spec.get("arch") != arch:
        raise WeightsError(f"{where}: architecture {spec.get('arch')} does not match this policy's {arch}")
    tensors = spec.get("tensors", [])
    try:
        names = [t["name"] for t in tensors]
        shapes = [tuple(t["shape"]) for t in tensors]
    except (KeyError, TypeError) as e:
        raise WeightsError(f"{where}: layout tensors are not {{name, shape}} entries ({e!r})") from None
    if names != list(own):
        raise WeightsError(f"{where}: tensor names {names} do not match {list(own)}")
    for name, shape in zip(names, shapes):
        if shape != tuple(own[name].shape):
            raise WeightsError(f"{where}: tensor {name} has shape {shape}, expected {tuple(own[name].shape)}")
