"""AlgoConfig.compile and AlgoConfig.precision (dac_ros/compiled.py): same seed, same result within a mode;
the announced eager fallback; bf16 refused without native support."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from dac_ros import compiled
from dac_ros.algos import ALGORITHMS
from dac_ros.config import config_for
from dac_ros.envs import env_spec
from dac_ros.types import Demonstrations, Transition

TASK = "Pendulum-v1"
SMALL = {"hidden": (32, 32), "warmup_steps": 0, "device": "cpu", "batch_size": 64}
EXTRA = {"dac": {"disc_hidden": (32, 32), "rnd_hidden": (32, 32), "rnd_epochs": 1}}


def trained(name: str, updates: int = 4, **overrides) -> object:
    spec = env_spec(TASK)
    od, ad, lo, hi = spec.dims()
    algo = ALGORITHMS[name](spec, config_for(name, TASK, {**SMALL, **EXTRA.get(name, {}), **overrides}), seed=3)
    rng = np.random.default_rng(0)
    if algo.uses_demonstrations:
        n = 200
        algo.set_demonstrations(Demonstrations(
            rng.normal(size=(n, od)).astype(np.float32), rng.uniform(lo, hi, (n, ad)).astype(np.float32),
            rng.normal(size=(n, od)).astype(np.float32), np.zeros(n, np.float32), np.zeros(n, np.float32),
            np.repeat(np.arange(4), n // 4), {}))
    for i in range(300):
        algo.observe(Transition(i, "test", i // 50, i % 50, 1, TASK, rng.normal(size=od).astype(np.float32),
                                rng.uniform(lo, hi).astype(np.float32), 1.0, 1.0,
                                rng.normal(size=od).astype(np.float32), False, i % 50 == 49))
    for _ in range(updates):
        algo.update()
    return algo


def parameters(algo) -> list[torch.Tensor]:
    return [p.detach().clone() for m in algo.modules().values() for p in m.parameters()]


@pytest.mark.parametrize("name", ["sac", "dac", "ddpgfd"])
def test_compiled_update_is_deterministic_and_close_to_eager(name, capsys):
    a, b = trained(name, compile=True), trained(name, compile=True)
    assert "update in" in capsys.readouterr().err  # the compile time is announced
    for p, q in zip(parameters(a), parameters(b)):
        assert torch.equal(p, q)
    eager = trained(name, compile=False)
    # The random draws run outside the compiled kernels, from the algorithm's generator, as in eager mode.
    assert torch.equal(a.generator.get_state(), eager.generator.get_state())
    for p, q in zip(parameters(a), parameters(eager)):
        torch.testing.assert_close(p, q, rtol=1e-4, atol=1e-5)


def test_compile_falls_back_to_eager_announced(monkeypatch, capsys):
    monkeypatch.setattr(compiled, "compile_available", lambda: "RuntimeError: no C++ compiler")
    fallback = trained("sac", compile=True)
    assert "torch.compile unavailable (RuntimeError: no C++ compiler); SAC updates run eagerly" in \
        capsys.readouterr().err
    for p, q in zip(parameters(fallback), parameters(trained("sac", compile=False))):
        assert torch.equal(p, q)


def test_bf16_refused_without_native_support(monkeypatch):
    monkeypatch.setattr(compiled, "cpu_flags", lambda: {"avx2", "fma"})
    with pytest.raises(ValueError, match="precision='bf16' needs native bfloat16"):
        trained("sac", updates=0, precision="bf16")
    with pytest.raises(ValueError, match="precision"):
        config_for("sac", TASK, {"precision": "fp16"})


@pytest.mark.skipif(not compiled.native_bf16(torch.device("cpu")), reason="no native bf16 on this CPU")
def test_bf16_hidden_layers_run_in_bfloat16_and_stay_near_fp32():
    bf16, fp32 = trained("sac", precision="bf16"), trained("sac")
    assert bf16.qf.bf16_hidden and bf16.policy.trunk.bf16_hidden and not fp32.qf.bf16_hidden
    assert bf16.policy.trunk.hidden_layers == (2,)  # the 32x32 layer; the 3-wide input layer stays float32
    a, b = parameters(bf16), parameters(fp32)
    assert any(not torch.equal(p, q) for p, q in zip(a, b))
    for p, q in zip(a, b):
        torch.testing.assert_close(p, q, rtol=0.05, atol=5e-3)
