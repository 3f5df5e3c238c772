"""AlgoConfig.compile and AlgoConfig.precision (algos/common/compiled.py): each off-policy update is one compiled
graph; same seed, same result within a mode; close to eager; ensembles; checkpoints resume exactly; the
announced eager fallback; bf16 refused without native support."""

from __future__ import annotations

import copy
import hashlib
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from dac_ros import machine
from dac_ros.algos import ALGORITHMS
from dac_ros.algos.common import compiled
from dac_ros.config import config_for
from dac_ros.envs import env_spec
from dac_ros.machine import native_bf16
from dac_ros.types import Demonstrations, Transition

TASK = "Pendulum-v1"
SMALL = {"hidden": (32, 32), "warmup_steps": 0, "device": "cpu", "batch_size": 64}
EXTRA = {"dac": {"disc_hidden": (32, 32), "rnd_hidden": (32, 32), "rnd_epochs": 1}}


def trained(name: str, updates: int = 4, seeds=None, **overrides) -> object:
    """`name` on Pendulum with small networks, random demonstrations and 300 random transitions (per seed for
    an ensemble of `seeds`), after `updates` updates."""
    spec = env_spec(TASK)
    od, ad, lo, hi = spec.dims()
    cfg = config_for(name, TASK, {**SMALL, **EXTRA.get(name, {}), **overrides})
    algo = ALGORITHMS[name](spec, cfg, **({"seeds": seeds} if seeds else {"seed": 3}))
    for e in range(algo.n_seeds):
        rng = np.random.default_rng(e)
        if algo.uses_demonstrations:
            n = 200
            demos = Demonstrations(
                rng.normal(size=(n, od)).astype(np.float32),
                rng.uniform(lo, hi, (n, ad)).astype(np.float32),
                rng.normal(size=(n, od)).astype(np.float32),
                np.zeros(n, np.float32),
                np.zeros(n, np.float32),
                np.repeat(np.arange(4), n // 4),
                {},
            )
            algo.set_demonstrations(demos, member=e) if seeds else algo.set_demonstrations(demos)
        for i in range(300):
            t = Transition(
                i,
                "test",
                i // 50,
                i % 50,
                1,
                TASK,
                rng.normal(size=od).astype(np.float32),
                rng.uniform(lo, hi).astype(np.float32),
                1.0,
                1.0,
                rng.normal(size=od).astype(np.float32),
                False,
                i % 50 == 49,
            )
            algo.replays[e].add_transition(t) if seeds else algo.observe(t)
    for _ in range(updates):
        algo.update()
    return algo


def parameters(algo) -> list[torch.Tensor]:
    return [p.detach().clone() for m in algo.modules().values() for p in m.parameters()]


def generator_states(algo) -> list[torch.Tensor]:
    return [g.get_state() for g in algo.generators]


def optimizer_states(algo) -> list[torch.Tensor]:
    return [
        v
        for opt in algo.optimizers().values()
        for st in opt.state_dict()["state"].values()
        for _, v in sorted(st.items())
    ]  # by key: a checkpoint read back from disk lists them sorted


def explained_step(algo):
    """torch._dynamo.explain of one compiled gradient step of `algo` (GraphUpdate's graph, on copies of the flat
    state), and the number of tensors passed into it (flat state and inputs); the step then runs on the state."""
    runner = compiled.GraphUpdate(algo)
    out = []

    def run(inputs):
        nets, extra, opts = runner.inputs()
        copies = torch.utils._pytree.tree_map(torch.clone, (nets, extra, opts))
        leaves = [t for t in torch.utils._pytree.tree_leaves((copies, inputs)) if torch.is_tensor(t)]
        out.append((torch._dynamo.explain(runner.graph)(*copies, inputs), len(leaves)))
        return runner.run(inputs)

    algo.graph_update(run)
    assert len(out) >= 1
    return out


def graph_count(explained: list) -> int:
    """Graphs dynamo makes of one compiled gradient step (`explained_step`'s explanations)."""
    counts = [(e.graph_count, [r.reason for r in e.break_reasons]) for e, _ in explained]
    assert counts and all(c == counts[0] for c in counts)
    assert not counts[0][1], counts[0][1]
    return counts[0][0]


UPDATES = 150
"""Updates in the compiled-against-eager comparison (small networks)."""
RTOL, ATOL = 1e-3, 1e-5
"""Tolerance of compiled against eager parameters after 2 * UPDATES updates (seen after 300: largest absolute
difference 1.2e-7 for SAC, 8.9e-8 for DAC)."""
CLOSE_UPDATES = {"ddpgfd": 50}
"""DDPGfD's prioritised replay turns rounding into other samples once priorities cross (seen: the same
parameters to 6e-8 after 60 updates, 1e-2 apart after 300), so its eager comparison stops at 50 updates."""


@pytest.mark.parametrize("name", ["sac", "dac", "ddpgfd"])
def test_compiled_update_is_one_graph_taking_flat_buffers_not_one_tensor_per_parameter(name):
    algo = trained(name, updates=2)
    steps = explained_step(algo)
    assert graph_count(steps) == 1
    (explained, n_tensors), *_ = steps
    flat = len(algo.modules()) + len(algo.extra_tensors()) + 3 * len(algo.optimizers()) + 1  # + Adam's biases
    n_params = sum(len(list(m.parameters())) for m in algo.modules().values())
    assert n_tensors - flat <= 16  # the batch, D_E batch and noise
    placeholders = [n for g in explained.graphs for n in g.graph.nodes if n.op == "placeholder"]
    buffers = sum(len(list(m.buffers())) for m in algo.modules().values())  # action bounds, RND statistics
    assert len(placeholders) <= n_tensors + buffers < n_params + flat  # per parameter: > n_params + 3 per Adam's


def assert_flat(algo) -> None:
    """Every parameter and Adam state tensor of `algo` is a view of its network's / optimiser's flat buffer."""
    buffers = algo.update.fn.buffers  # the GraphUpdate built at the first compiled update
    assert buffers.intact()

    def storage(t):
        return t.untyped_storage().data_ptr()

    for name, m in algo.modules().items():
        flat = buffers.flats[name]
        assert all(storage(p) == storage(flat) for p in m.parameters())
        assert torch.equal(torch.cat([p.detach().reshape(-1) for p in m.parameters()]), flat)
    for name, opt in algo.optimizers().items():
        for k, flat in buffers.opt_state[name].items():
            per_param = [opt.state[p][k] for p in opt.param_groups[0]["params"]]
            assert all(storage(t) == storage(flat) for t in per_param)
            assert torch.equal(torch.cat([t.reshape(-1) for t in per_param]), flat)


@pytest.mark.parametrize("name", ["sac", "dac"])
def test_parameters_stay_flat_views_through_checkpoint_resume_and_eager_adam_resumes(name, tmp_path):
    from dac_ros.run.checkpoint import load_checkpoint, save_checkpoint

    a = trained(name, 3, compile=True)
    assert_flat(a)
    save_checkpoint(tmp_path / "ckpt", *a.state_dict())
    expected = [trained(name, 3, compile=True) for _ in range(2)]
    for _ in range(4):
        a.update()
    a.load_state_dict(*load_checkpoint(tmp_path / "ckpt"))  # the optimisers' load makes new state tensors
    assert not a.update.fn.buffers.intact()
    a.updates = 3
    for _ in range(4):
        sa, se = a.update(), expected[0].update()
        assert all(torch.equal(sa[k], se[k]) for k in sa)
    assert_flat(a)  # rebound: views again, holding the loaded values, stepped on
    for p, q in zip(parameters(a), parameters(expected[0])):
        assert torch.equal(p, q)
    for p, q in zip(optimizer_states(a), optimizer_states(expected[0])):
        assert torch.equal(p, q)
    eager = trained(name, 0, compile=False)  # compile off: eager Adam resumes from the compiled checkpoint
    eager.load_state_dict(*load_checkpoint(tmp_path / "ckpt"))
    eager.updates = 3
    for _ in range(4):
        eager.update(), expected[1].update()
    for p, q in zip(parameters(eager), parameters(expected[1])):
        torch.testing.assert_close(p, q, rtol=RTOL, atol=ATOL)
    for p, q in zip(optimizer_states(eager), optimizer_states(expected[1])):
        torch.testing.assert_close(p, q, rtol=RTOL, atol=ATOL)


@pytest.mark.parametrize("name", ["sac", "dac", "ddpgfd"])
def test_compiled_update_is_deterministic_resumes_exactly_and_is_close_to_eager(name, capsys):
    a = trained(name, UPDATES, compile=True)
    assert "update in" in capsys.readouterr().err  # the compile time is announced
    checkpoint = copy.deepcopy(a.state_dict())
    b = trained(name, UPDATES, compile=True)  # same seed, run again: bit-identical
    for p, q in zip(parameters(a), parameters(b)):
        assert torch.equal(p, q)
    for p, q in zip(optimizer_states(a), optimizer_states(b)):
        assert torch.equal(p, q)
    for _ in range(3):  # b moves on, then resumes from a's checkpoint: it must continue exactly as a does
        b.update()
    assert any(not torch.equal(p, q) for p, q in zip(parameters(a), parameters(b)))
    b.load_state_dict(*checkpoint)
    b.updates = a.updates  # the update counter (DDPGfD's beta) travels in the training core's counters
    for _ in range(UPDATES):
        sa, sb = a.update(), b.update()
    assert sa.keys() == sb.keys() and all(torch.equal(sa[k], sb[k]) for k in sa)
    for p, q in zip(parameters(a), parameters(b)):
        assert torch.equal(p, q)
    for p, q in zip(optimizer_states(a), optimizer_states(b)):
        assert torch.equal(p, q)
    steps = {float(st["step"]) for opt in a.optimizers().values() for st in opt.state_dict()["state"].values()}
    assert steps == {2.0 * UPDATES + getattr(a, "pretrain_steps", 0)}  # Adam's own state, stepped in place

    if name in CLOSE_UPDATES:
        a = trained(name, CLOSE_UPDATES[name], compile=True)
    eager = trained(name, CLOSE_UPDATES.get(name, 2 * UPDATES), compile=False)
    # The random draws run outside the graph, from the algorithm's generator, in eager mode's order.
    assert all(torch.equal(g, h) for g, h in zip(generator_states(a), generator_states(eager)))
    for p, q in zip(parameters(a), parameters(eager)):
        torch.testing.assert_close(p, q, rtol=RTOL, atol=ATOL)
    for p, q in zip(optimizer_states(a), optimizer_states(eager)):
        torch.testing.assert_close(p, q, rtol=RTOL, atol=ATOL)


def test_dac_exact_log_pi_compiled_is_close_to_eager_and_moves_the_policy_elsewhere():
    a = trained("dac", UPDATES, compile=True, exact_log_pi=True)
    eager = trained("dac", UPDATES, compile=False, exact_log_pi=True)
    plain = trained("dac", UPDATES, compile=False)
    for p, q in zip(a.policy.parameters(), eager.policy.parameters()):
        torch.testing.assert_close(p, q, rtol=RTOL, atol=ATOL)
    assert any(
        not torch.allclose(p, q, rtol=RTOL, atol=ATOL)
        for p, q in zip(eager.policy.parameters(), plain.policy.parameters())
    )


def test_dac_mu_factor_reaches_the_compiled_update():
    a = trained("dac", UPDATES, compile=True, mu_factor=10.0)
    eager = trained("dac", UPDATES, compile=False, mu_factor=10.0)
    plain = trained("dac", UPDATES, compile=False)
    for p, q in zip(parameters(a), parameters(eager)):
        torch.testing.assert_close(p, q, rtol=RTOL, atol=ATOL)
    assert any(not torch.allclose(p, q, rtol=RTOL, atol=ATOL) for p, q in zip(parameters(eager), parameters(plain)))


@pytest.mark.parametrize("name", ["sac", "dac"])
def test_compiled_ensemble_is_one_graph_and_close_to_eager(name):
    seeds = [3, 5]
    assert graph_count(explained_step(trained(name, updates=2, seeds=seeds))) == 1
    a, eager = trained(name, 50, seeds=seeds, compile=True), trained(name, 50, seeds=seeds, compile=False)
    assert all(torch.equal(g, h) for g, h in zip(generator_states(a), generator_states(eager)))
    assert len(a.generators) == 2
    for p, q in zip(parameters(a), parameters(eager)):
        torch.testing.assert_close(p, q, rtol=RTOL, atol=ATOL)
    for p, q in zip(optimizer_states(a), optimizer_states(eager)):
        torch.testing.assert_close(p, q, rtol=RTOL, atol=ATOL)


def digest(algo) -> str:
    """sha256 of every parameter's bytes."""
    h = hashlib.sha256()
    for p in parameters(algo):
        h.update(p.numpy().tobytes())
    return h.hexdigest()


FRESH_DAC = (
    "import sys, torch; sys.path.insert(0, 'tests'); torch.set_num_threads(1); "
    "from test_compiled import trained, digest; print(digest(trained('dac', 10, compile=True)))"
)


def test_compiled_result_does_not_depend_on_what_compiled_before_in_the_process():
    """DAC compiled after SAC in one process (a test worker, a study worker running trial after
    trial, a benchmark) equals DAC compiled in a fresh process, bit for bit: GraphUpdate compiles with
    dynamic=False. Left to dynamo's automatic dynamic shapes, the earlier compiles of the same graph_fn marked
    the flat buffers' sizes dynamic and DAC's graph came out symbolic-shaped, with other float rounding (seen:
    the compiled lockstep-over-DDS test failing on a 1-ulp action in CI)."""
    fresh = subprocess.run(
        [sys.executable, "-c", FRESH_DAC], cwd=Path(__file__).parents[1], capture_output=True, text=True, timeout=600
    )
    assert fresh.returncode == 0, fresh.stderr[-3000:]
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        trained("sac", 1, compile=True, batch_size=32)  # graph_fn compiled before at other sizes
        assert digest(trained("dac", 10, compile=True)) == fresh.stdout.split()[-1]
    finally:
        torch.set_num_threads(threads)


def test_compile_falls_back_to_eager_announced(monkeypatch, capsys):
    monkeypatch.setattr(compiled, "compile_available", lambda: "RuntimeError: no C++ compiler")
    fallback = trained("sac", compile=True)
    assert (
        "torch.compile unavailable (RuntimeError: no C++ compiler); SAC updates run eagerly" in capsys.readouterr().err
    )
    for p, q in zip(parameters(fallback), parameters(trained("sac", compile=False))):
        assert torch.equal(p, q)


def test_bf16_refused_without_native_support(monkeypatch):
    monkeypatch.setattr(machine, "cpu_flags", lambda: {"avx2", "fma"})
    with pytest.raises(ValueError, match="precision='bf16' needs native bfloat16"):
        trained("sac", updates=0, precision="bf16")
    with pytest.raises(ValueError, match="precision"):
        config_for("sac", TASK, {"precision": "fp16"})


@pytest.mark.skipif(not native_bf16(torch.device("cpu")), reason="no native bf16 on this CPU")
def test_bf16_hidden_layers_run_in_bfloat16_and_stay_near_fp32():
    bf16, fp32 = trained("sac", precision="bf16"), trained("sac")
    assert bf16.qf.bf16_hidden and bf16.policy.trunk.bf16_hidden and not fp32.qf.bf16_hidden
    assert bf16.policy.trunk.hidden_layers == (2,)  # the 32x32 layer; the 3-wide input layer stays float32
    a, b = parameters(bf16), parameters(fp32)
    assert any(not torch.equal(p, q) for p, q in zip(a, b))
    for p, q in zip(a, b):
        torch.testing.assert_close(p, q, rtol=0.05, atol=5e-3)


def state_snapshot(algo) -> list[torch.Tensor]:
    """Every tensor an update may change, and torch's global RNG."""
    return [
        *parameters(algo),
        *generator_states(algo),
        torch.get_rng_state(),
        *(v.detach().clone() for v in algo.extra_tensors().values()),
        *(b.clone() for m in algo.modules().values() for b in m.buffers()),
    ]


@pytest.mark.parametrize(
    "name,seeds,demos_first",
    [("sac", None, True), ("dac", None, True), ("dac", None, False), ("ddpgfd", None, True), ("dac", [3, 5], True)],
)
def test_warm_up_compiles_at_start_up_and_changes_nothing(name, seeds, demos_first, capsys):
    """Algorithm.warm_up (the learner node's, before it spins): the compile happens there, on synthetic data;
    every piece of state is as before; the updates after it run the graph compiled there (no recompile) and
    equal those of a run that compiled at its first update, bit for bit."""
    a = trained(name, 0, seeds=seeds, compile=True)
    if not demos_first and a.uses_demonstrations:  # the learner node warms up before D_E arrives
        a.demo_sets = [None] * a.n_seeds
    before, replay_sizes = state_snapshot(a), [len(r) for r in a.replays]
    assert not optimizer_states(a)  # no update yet: Adam has no state
    seconds = a.warm_up()
    assert seconds is not None and seconds > 0
    assert "update in" in capsys.readouterr().err  # the compile is announced once, here
    after = state_snapshot(a)
    assert len(before) == len(after) and all(torch.equal(x, y) for x, y in zip(before, after))
    assert [len(r) for r in a.replays] == replay_sizes and a.updates == 0
    assert optimizer_states(a) and all(not v.any() for v in optimizer_states(a))  # step 0, zero moments
    assert a.warm_up() is None  # compiled already
    if not demos_first:
        return
    graphs = torch._dynamo.utils.counters["stats"]["unique_graphs"]
    for _ in range(5):
        a.update()
    assert torch._dynamo.utils.counters["stats"]["unique_graphs"] == graphs  # no recompile at the first update
    assert "update in" not in capsys.readouterr().err
    b = trained(name, 5, seeds=seeds, compile=True)  # compiled at its first update
    for p, q in zip(state_snapshot(a) + optimizer_states(a), state_snapshot(b) + optimizer_states(b)):
        assert torch.equal(p, q)


def test_warm_up_does_nothing_eagerly():
    assert trained("dac", 0, compile=False).warm_up() is None


@pytest.mark.parametrize("name", ["sac", "ddpgfd"])
def test_bias_corrections_inside_the_graph_agree_with_the_host_ones(name, monkeypatch):
    """The CUDA form of the compiled update (Adam's bias corrections computed from the step vectors inside the
    graph, no host read per update; `compiled.BIAS_IN_GRAPH`), run here on the CPU: one graph still, and the
    same training as the host form to float rounding, Adam's step counters exactly."""
    host = trained(name, 60, compile=True)
    monkeypatch.setattr(compiled, "BIAS_IN_GRAPH", True)
    graphs = torch._dynamo.utils.counters["stats"]["unique_graphs"]
    inside = trained(name, 60, compile=True)
    assert torch._dynamo.utils.counters["stats"]["unique_graphs"] == graphs + 1  # one graph, no break
    assert inside.update.fn.bias_in_graph and not host.update.fn.bias_in_graph
    assert not inside.update.fn.cudagraphs  # CUDA graphs only on a CUDA device
    for p, q in zip(parameters(host), parameters(inside)):
        torch.testing.assert_close(p, q, rtol=1e-4, atol=1e-6)
    assert [float(t) for t in optimizer_states(host) if t.dim() == 0] == [
        float(t) for t in optimizer_states(inside) if t.dim() == 0
    ]
