"""RLPD (dac_ros/algos/rlpd.py, docs/baselines.md "RLPD"): its defaults, the symmetric sampling, the critic,
actor and temperature losses against their formulas evaluated here, the update-to-data ratio, checkpoints, the
study's methods and the compiled path against eager."""

from __future__ import annotations

import copy
import json

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from dac_ros.algos import ALGORITHMS
from dac_ros.config import config_for
from dac_ros.envs import env_spec
from dac_ros.types import Demonstrations, Transition

TASK = "Pendulum-v1"
SMALL = {"hidden": (32, 32), "warmup_steps": 0, "device": "cpu", "batch_size": 64, "compile": False}
N_DEMO = 200


def demonstrations(od: int, ad: int, lo, hi, seed: int = 0) -> Demonstrations:
    """Random D_E whose rewards (1000 + row) no replay row has (the replay's are below 1)."""
    rng = np.random.default_rng(seed)
    n = N_DEMO
    dones = np.zeros(n, np.float32)
    dones[n // 4 - 1] = 1.0
    return Demonstrations(
        rng.normal(size=(n, od)).astype(np.float32),
        rng.uniform(lo, hi, (n, ad)).astype(np.float32),
        rng.normal(size=(n, od)).astype(np.float32),
        1000.0 + np.arange(n, dtype=np.float32),
        dones,
        np.repeat(np.arange(4), n // 4),
        {},
    )


def transition(i: int, rng: np.random.Generator, od: int, lo, hi) -> Transition:
    return Transition(
        i,
        "test",
        i // 50,
        i % 50,
        1,
        TASK,
        rng.normal(size=od).astype(np.float32),
        rng.uniform(lo, hi).astype(np.float32),
        float(rng.uniform(-1, 1)),
        1.0,
        rng.normal(size=od).astype(np.float32),
        i % 37 == 36,
        i % 50 == 49,
    )


def filled(updates: int = 0, n_transitions: int = 300, **overrides):
    """RLPD on Pendulum with small networks, random D_E and `n_transitions` random transitions, after `updates`."""
    spec = env_spec(TASK)
    od, ad, lo, hi = spec.dims()
    algo = ALGORITHMS["rlpd"](spec, config_for("rlpd", TASK, {**SMALL, **overrides}), seed=3)
    algo.set_demonstrations(demonstrations(od, ad, lo, hi))
    rng = np.random.default_rng(1)
    for i in range(n_transitions):
        algo.observe(transition(i, rng, od, lo, hi))
    for _ in range(updates):
        algo.update()
    return algo


def clone_generator(g: torch.Generator) -> torch.Generator:
    return torch.Generator().set_state(g.get_state())


def redraw(algo, gen: torch.Generator, actor: bool, rows_only: bool = False):
    """The draws of one update, made independently on a copy of its generator, in the documented order: replay
    rows, D_E rows, the subset of the target ensemble, the noise of a', on an actor update that of a."""
    b, k = algo.cfg.batch_size, int(round(algo.cfg.offline_ratio * algo.cfg.batch_size))
    replay, demos = algo.replay, algo.demos
    idx = torch.randint(0, len(replay), (b - k,), generator=gen)
    j = torch.randint(0, demos.obs.shape[0], (k,), generator=gen)
    rows = {
        f: torch.cat([getattr(replay, f)[idx], getattr(demos, f)[j]])
        for f in ("obs", "actions", "rewards", "next_obs", "dones")
    }
    if rows_only:
        return rows, None, None, None
    subset = torch.randperm(algo.cfg.n_critics, generator=gen)[: algo.cfg.critic_subset]
    next_eps = torch.randn(b, algo.act_dim, generator=gen)
    eps = torch.randn(b, algo.act_dim, generator=gen) if actor else None
    return rows, subset, next_eps, eps


def member_q(qf_state: dict[str, torch.Tensor], i: int, obs, act, layer_norm: bool) -> torch.Tensor:
    """Q_i(s, a) of ensemble member i, evaluated from its weight matrices: x W_l + b_l, then LayerNorm (no
    affine) and ReLU after every hidden layer."""
    n_layers = len({k.split(".")[1] for k in qf_state})
    x = torch.cat([obs, act], -1).double()
    for layer in range(n_layers):
        w, b = qf_state[f"layers.{layer}.weight"][i].double(), qf_state[f"layers.{layer}.bias"][i, 0].double()
        x = x @ w + b
        if layer < n_layers - 1:
            if layer_norm:
                x = (x - x.mean(-1, keepdim=True)) / torch.sqrt(x.var(-1, unbiased=False, keepdim=True) + 1e-5)
            x = F.relu(x)
    return x.squeeze(-1)


def tanh_gaussian(policy, obs, eps):
    """(a, log pi(a|s)) of the pre-update policy with the noise eps, from its mean and log std by hand."""
    with torch.no_grad():
        mean, log_std = (t.double() for t in policy._dist_params(obs))
    u = mean + log_std.exp() * eps.double()
    scale, bias = policy.action_scale.double(), policy.action_bias.double()
    normal = torch.distributions.Normal(mean, log_std.exp()).log_prob(u).sum(-1)
    log_pi = normal - torch.log(scale * (1 - torch.tanh(u) ** 2)).sum(-1)
    return torch.tanh(u) * scale + bias, log_pi


# ---- defaults -------------------------------------------------------------------------------------------------


def test_defaults_are_the_published_recipe():
    cfg = config_for("rlpd", "Hopper-v5")
    assert (cfg.updates_per_step, cfg.n_critics, cfg.critic_subset, cfg.critic_layer_norm) == (20, 10, 2, True)
    assert (cfg.offline_ratio, cfg.backup_entropy, cfg.target_entropy_scale, cfg.warmup_steps) == (0.5, True, 0.5, 5000)
    assert (cfg.batch_size, cfg.lr, cfg.tau, cfg.gamma, cfg.hidden, cfg.init_entropy_coef) == (
        256,
        3e-4,
        0.005,
        0.99,
        (256, 256),
        1.0,
    )
    spec = env_spec("Hopper-v5")
    algo = ALGORITHMS["rlpd"](spec, config_for("rlpd", "Hopper-v5", {"hidden": (16, 16), "compile": False}))
    assert algo.qf.n == 10 and algo.qf.layer_norm and algo.qf_target.n == 10
    assert algo.target_entropy == -0.5 * spec.act_dim and algo.actor_interval == 20
    assert algo.demo_rows_per_batch == 128 and algo.uses_demonstrations and not algo.supports_ensemble
    with pytest.raises(ValueError, match="critic_subset"):
        config_for("rlpd", TASK, {"n_critics": 2, "critic_subset": 3})
    with pytest.raises(ValueError, match="sac or dac"):
        ALGORITHMS["rlpd"](env_spec(TASK), config_for("rlpd", TASK, SMALL), seeds=[0, 1])


# ---- sampling -------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("ratio", [0.5, 0.25])
def test_sampling_is_replay_rows_then_demo_rows_from_one_generator(ratio):
    algo = filled(offline_ratio=ratio)
    gen = clone_generator(algo.generator)
    batch = algo.sample()
    rows, *_ = redraw(algo, gen, actor=False, rows_only=True)
    for f in rows:
        assert torch.equal(getattr(batch, f), rows[f]), f
    k = int(round(ratio * 64))
    assert ((batch.rewards >= 1000).sum() == k) and bool((batch.rewards[-k:] >= 1000).all())  # D_E's: the last k
    assert torch.equal(algo.generator.get_state(), gen.get_state())
    assert torch.equal(filled(offline_ratio=0.0).sample().rewards < 1000, torch.ones(64, dtype=torch.bool))


# ---- the losses -----------------------------------------------------------------------------------------------


@pytest.mark.parametrize("backup_entropy", [True, False])
def test_critic_loss_is_the_min_over_a_random_subset_of_the_target_ensemble(backup_entropy):
    algo = filled(updates=3, backup_entropy=backup_entropy, updates_per_step=4)  # the 4th: also an actor update
    cfg = algo.cfg
    gen = clone_generator(algo.generator)
    policy = copy.deepcopy(algo.policy)
    qf = {k: v.detach().clone() for k, v in algo.qf.state_dict().items()}
    qf_target = {k: v.detach().clone() for k, v in algo.qf_target.state_dict().items()}
    alpha = float(algo.log_alpha.detach().exp())
    stats = algo.update()
    rows, subset, next_eps, _ = redraw(algo, gen, actor=True)
    assert len(set(subset.tolist())) == 2

    next_a, next_log_pi = tanh_gaussian(policy, rows["next_obs"], next_eps)
    target_qs = torch.stack([member_q(qf_target, int(j), rows["next_obs"], next_a.float(), True) for j in subset])
    soft = target_qs.min(0).values - (alpha * next_log_pi if backup_entropy else 0.0)
    y = rows["rewards"].double() + cfg.gamma * (1 - rows["dones"].double()) * soft
    qs = torch.stack([member_q(qf, i, rows["obs"], rows["actions"], True) for i in range(10)])
    want = ((qs - y) ** 2).mean()
    assert float(stats["loss/q"]) == pytest.approx(float(want), rel=1e-5)
    assert float(stats["q_mean"]) == pytest.approx(float(qs.mean()), rel=1e-5, abs=1e-6)
    every = torch.stack([member_q(qf_target, j, rows["next_obs"], next_a.float(), True) for j in range(10)])
    y_all = rows["rewards"].double() + cfg.gamma * (1 - rows["dones"].double()) * (
        every.min(0).values - (alpha * next_log_pi if backup_entropy else 0.0)
    )
    assert abs(float(((qs - y_all) ** 2).mean()) - float(want)) > 1e-4  # the subset, not all ten, sets the target


@pytest.mark.parametrize("alpha0", [1.0, 1e-6])  # 1e-6: gradients near Adam's eps, so the loss's scale shows
def test_actor_loss_is_the_mean_of_the_updated_ensemble_and_the_temperature_loss_alpha_times_entropy_gap(alpha0):
    algo = filled(updates=3, updates_per_step=4, init_entropy_coef=alpha0)
    gen = clone_generator(algo.generator)
    policy = copy.deepcopy(algo.policy)
    log_alpha = algo.log_alpha.detach().clone()
    alpha_opt_state = copy.deepcopy(algo.alpha_optimizer.state_dict())
    stats = algo.update()
    rows, _, _, eps = redraw(algo, gen, actor=True)
    a, log_pi = tanh_gaussian(policy, rows["obs"], eps)
    with torch.no_grad():  # the critic after this update's step (the actor step does not change it)
        qs = algo.qf(rows["obs"], a.float()).double()
    alpha = log_alpha.double().exp()
    want = (alpha * log_pi - qs.mean(0)).mean()
    assert float(stats["loss/policy"]) == pytest.approx(float(want), rel=1e-4, abs=1e-5)
    assert abs(float((alpha * log_pi - qs.min(0).values).mean()) - float(want)) > 1e-4  # mean, not min
    entropy = -log_pi.mean()
    assert float(stats["entropy"]) == pytest.approx(float(entropy), rel=1e-4, abs=1e-5)

    la = log_alpha.clone().requires_grad_(True)  # the temperature step: Adam on alpha (H - H_target) in log alpha
    opt = torch.optim.Adam([la], lr=algo.cfg.lr)
    opt.load_state_dict(alpha_opt_state) if alpha_opt_state["state"] else None
    (la.exp() * (float(entropy) - (-0.5 * algo.act_dim))).backward()
    opt.step()
    assert float(algo.log_alpha.detach()) == pytest.approx(float(la.detach()), abs=1e-7)
    assert float(algo.log_alpha.detach()) != float(log_alpha)


def test_actor_and_temperature_step_once_per_cycle_of_k_critic_updates():
    algo = filled(updates_per_step=4)
    for i in range(1, 9):
        policy = [p.detach().clone() for p in algo.policy.parameters()]
        log_alpha = float(algo.log_alpha.detach())
        stats = algo.update()
        actor = i % 4 == 0
        assert ("loss/policy" in stats) == actor
        changed = any(not torch.equal(p, q) for p, q in zip(policy, algo.policy.parameters()))
        assert changed == actor and (float(algo.log_alpha.detach()) != log_alpha) == actor
    steps = lambda opt: {int(st["step"]) for st in opt.state.values()}  # noqa: E731
    assert steps(algo.q_optimizer) == {8} and steps(algo.policy_optimizer) == {2} and steps(algo.alpha_optimizer) == {2}
    assert filled(updates_per_step=4, actor_update_interval=2).actor_interval == 2


def test_update_to_data_ratio_k_updates_per_environment_step():
    from dac_ros.run.core import TrainingCore

    spec = env_spec(TASK)
    od, ad, lo, hi = spec.dims()
    cfg = config_for("rlpd", TASK, {**SMALL, "batch_size": 16, "updates_per_step": 5, "warmup_steps": 30})
    core = TrainingCore(spec, "rlpd", seed=0, algo_config=cfg)
    assert core.needs_demonstrations
    core.set_demonstrations(demonstrations(od, ad, lo, hi))
    rng = np.random.default_rng(0)
    reports = [core.add_transition(transition(i, rng, od, lo, hi)) for i in range(40)]
    assert [r.updates for r in reports] == [0] * 29 + [5] * 11  # from the 30th step on (warm-up 30), K = 5 each
    assert core.algo.updates == 55 and "loss/policy" in reports[-1].stats  # each step's last update: the actor's
    assert {int(st["step"]) for st in core.algo.policy_optimizer.state.values()} == {11}


# ---- persistence ----------------------------------------------------------------------------------------------


def test_checkpoint_round_trip_through_the_training_core_resumes_bit_for_bit(tmp_path):
    from dac_ros.run.core import TrainingCore

    spec = env_spec(TASK)
    od, ad, lo, hi = spec.dims()
    cfg = config_for("rlpd", TASK, {**SMALL, "batch_size": 16, "updates_per_step": 3, "warmup_steps": 20})
    rng = np.random.default_rng(0)
    stream = [transition(i, rng, od, lo, hi) for i in range(40)]
    core = TrainingCore(spec, "rlpd", seed=0, algo_config=cfg)
    core.set_demonstrations(demonstrations(od, ad, lo, hi))
    for t in stream[:25]:
        core.add_transition(t)
    core.algo.update()  # a free-running learner's extra update: the saved counter is mid-cycle (19 of K = 3)
    core.save(tmp_path / "ckpt")
    other = TrainingCore(spec, "rlpd", seed=5, algo_config=cfg)
    other.load(tmp_path / "ckpt")
    assert other.algo.updates == core.algo.updates == 19 and other.demo_size == N_DEMO
    assert torch.equal(other.algo.demos.rewards, core.algo.demos.rewards) and len(other.algo.replay) == 25
    for t in stream[25:]:
        a, b = core.add_transition(t), other.add_transition(t)
        assert a.updates == b.updates == 3 and a.stats.keys() == b.stats.keys()
        assert all(torch.equal(a.stats[k], b.stats[k]) for k in a.stats)
    for m, n in zip(core.algo.modules().values(), other.algo.modules().values()):
        assert all(torch.equal(p, q) for p, q in zip(m.state_dict().values(), n.state_dict().values()))
    assert torch.equal(core.algo.log_alpha, other.algo.log_alpha)
    assert torch.equal(core.algo.generator.get_state(), other.algo.generator.get_state())
    for opt, other_opt in zip(core.algo.optimizers().values(), other.algo.optimizers().values()):
        for st, ot in zip(opt.state.values(), other_opt.state.values()):
            assert all(torch.equal(st[k], ot[k]) for k in st)


def test_dac_train_runs_rlpd_from_a_bag(tmp_path, capsys):
    from dac_ros import bags
    from dac_ros.envs import make_env
    from dac_ros.run.cli import main

    env = make_env(TASK, 10)
    rng = np.random.default_rng(0)
    ts, seq = [], 0
    for ep in range(3):
        obs, _ = env.reset(seed=ep)
        for step in range(40):
            action = rng.uniform(-2, 2, 1).astype(np.float32)
            nxt, r, term, trunc, info = env.step(action)
            ts.append(
                Transition(
                    seq,
                    "expert",
                    ep,
                    step,
                    1,
                    TASK,
                    np.asarray(obs, np.float32),
                    action,
                    float(r),
                    float(info["true_reward"]),
                    np.asarray(nxt, np.float32),
                    bool(term),
                    bool(trunc) or step == 39,
                )
            )
            seq, obs = seq + 1, nxt
    bag = bags.write_demonstration_bag(tmp_path / "bag", ts, {"recorder": "tests"})
    argv = [
        "--algorithm",
        "rlpd",
        "--task",
        TASK,
        "--demos",
        str(bag),
        "--steps",
        "300",
        "--eval-interval",
        "150",
        "--eval-episodes",
        "1",
        "--threads",
        "1",
        "--set",
        "hidden=[16,16]",
        "batch_size=32",
        "warmup_steps=100",
        "updates_per_step=2",
        "--no-compile",
        "--output",
        str(tmp_path / "run"),
        "--checkpoint-dir",
        "",
    ]
    assert main(argv) == 0
    rows = [json.loads(line) for line in capsys.readouterr().out.splitlines() if line.startswith("{")]
    assert [r["env_step"] for r in rows] == [150, 300]  # Pendulum-v1 is not MuJoCo: no checkpoints
    assert (tmp_path / "run" / "results.csv").exists()


# ---- the study ------------------------------------------------------------------------------------------------


def test_study_methods_and_labels(capsys):
    from dac_ros.experiments.methods import COST_TIER, FIG1_METHODS, METHODS, MODERN
    from dac_ros.experiments.plots import COLORS, LABELS
    from dac_ros.experiments.study import main

    assert METHODS["rlpd"] == ("rlpd", {}) and "rlpd" in MODERN and "rlpd" not in FIG1_METHODS
    utd = [m for m in METHODS if m.startswith("rlpd_utd")]
    assert utd and all(METHODS[m] == ("rlpd", {"updates_per_step": int(m[len("rlpd_utd") :])}) for m in utd)
    assert all(m in COST_TIER and m in LABELS and m in COLORS for m in ("rlpd", *utd))
    assert LABELS["rlpd"] == "RLPD"
    assert (
        main(
            [
                "--tasks",
                "Hopper-v5",
                "--methods",
                "all",
                "--seeds",
                "0",
                "--dry-run",
                "--out",
                "/nonexistent/o",
                "--state",
                "/nonexistent/s",
            ]
        )
        == 0
    )
    listed = capsys.readouterr().out
    assert "Hopper-v5/ddpgfd_s0" in listed and "rlpd" not in listed  # `--methods all` is the paper's methods
    assert (
        main(
            [
                "--tasks",
                "Hopper-v5",
                "--methods",
                "rlpd,rlpd_utd5",
                "--seeds",
                "0",
                "--dry-run",
                "--out",
                "/nonexistent/o",
                "--state",
                "/nonexistent/s",
            ]
        )
        == 0
    )
    listed = capsys.readouterr().out
    assert "Hopper-v5/rlpd_s0" in listed and "Hopper-v5/rlpd_utd5_s0  {'updates_per_step': 5}" in listed


# ---- compile=true ---------------------------------------------------------------------------------------------


def test_compiled_matches_eager_and_warm_up_compiles_both_graphs_leaving_state_alone():
    from dac_ros.algos.common import compiled

    assert compiled.compile_available() == "", compiled.compile_available()  # a C++ compiler is a dependency
    eager = filled(updates_per_step=3)
    fast = filled(updates_per_step=3, compile=True)
    before = [p.detach().clone() for m in fast.modules().values() for p in m.parameters()]
    gen = fast.generator.get_state()
    assert fast.warm_up() is not None
    assert all(torch.equal(p, q) for p, q in zip(before, (p for m in fast.modules().values() for p in m.parameters())))
    assert torch.equal(fast.generator.get_state(), gen) and fast.updates == 0
    graphs = fast.update.fn  # the GraphUpdate: both graphs already compiled by warm_up
    compiled_graphs = torch._dynamo.utils.counters["stats"]["unique_graphs"]
    for i in range(12):
        a, b = eager.update(), fast.update()
        assert a.keys() == b.keys(), i
        for k in a:
            assert torch.allclose(a[k], b[k], rtol=1e-4, atol=1e-5), (i, k, a[k], b[k])
    assert fast.update.fn is graphs and torch._dynamo.utils.counters["stats"]["unique_graphs"] == compiled_graphs
    for m, n in zip(eager.modules().values(), fast.modules().values()):
        for p, q in zip(m.parameters(), n.parameters()):
            assert torch.allclose(p, q, rtol=1e-3, atol=1e-5)
    assert torch.allclose(eager.log_alpha, fast.log_alpha, atol=1e-6)
    assert torch.equal(eager.generator.get_state(), fast.generator.get_state())
    steps = lambda algo: [int(st["step"]) for opt in algo.optimizers().values() for st in opt.state.values()]  # noqa: E731
    assert steps(eager) == steps(fast)
