"""The training core's contract, same-seed determinism and exact checkpoint/resume of the in-process trainer
(the environments and the delayed reward: test_envs.py)."""

from __future__ import annotations

import shutil

import numpy as np
import pytest
import torch

from dac_ros.algos.common.networks import RNDSupport
from dac_ros.config import RunConfig
from dac_ros.envs import EnvSpec, make_env
from dac_ros.run.core import TrainingCore
from dac_ros.run.hooks import RunHooks
from dac_ros.run.trainer import InProcessTrainer
from dac_ros.weights import WeightsError


def tiny_run(steps: int, **kw) -> RunConfig:
    algo = {"warmup_steps": 100, "hidden": (32, 32), "batch_size": 32, "replay_size": 10_000}
    algo.update(kw.pop("algo", {}))
    return RunConfig(
        task="InvertedPendulum-v5",
        algorithm=kw.pop("algorithm", "sac"),
        seed=kw.pop("seed", 7),
        total_steps=steps,
        eval_interval=kw.pop("eval_interval", 150),
        eval_episodes=2,
        reward_delay=10,
        algo=algo,
        **kw,
    )


def params(trainer: InProcessTrainer) -> list[torch.Tensor]:
    return [p.detach().clone() for m in trainer.core.algo.modules().values() for p in m.state_dict().values()]


def test_core_does_k_updates_per_transition_after_warmup_and_emits_versions():
    run = tiny_run(300, algo={"updates_per_step": 3})
    trainer = InProcessTrainer(run)
    trainer.train()
    core = trainer.core
    assert core.env_steps == 300
    assert core.update_steps == 3 * (300 - 100 + 1)  # K per transition from the warm-up'th one on
    assert core.policy_version == 1 + core.update_steps  # W = 1: one version per update
    assert trainer.actor.version == core.policy_version


def test_weights_interval_w():
    trainer = InProcessTrainer(tiny_run(200, weights_interval=10))
    trainer.train()
    assert trainer.core.update_steps == 101
    assert trainer.core.policy_version == 1 + 101 // 10


@pytest.mark.parametrize("algorithm", ["sac", "dac"])
def test_same_seed_same_result_bit_for_bit(algorithm, tmp_path):
    demos = make_demo_npz(tmp_path) if algorithm == "dac" else ""
    runs = [
        InProcessTrainer(
            tiny_run(320, algorithm=algorithm, demos=demos, algo={"rnd_epochs": 2} if algorithm == "dac" else {})
        )
        for _ in range(2)
    ]
    for r in runs:
        r.train()
    a, b = (params(r) for r in runs)
    assert all(torch.equal(x, y) for x, y in zip(a, b))
    assert [e.returns for e in runs[0].evaluations] == [e.returns for e in runs[1].evaluations]
    other = InProcessTrainer(
        tiny_run(320, algorithm=algorithm, demos=demos, seed=8, algo={"rnd_epochs": 2} if algorithm == "dac" else {})
    )
    other.train()
    assert not all(torch.equal(x, y) for x, y in zip(a, params(other)))


@pytest.mark.parametrize("algorithm", ["sac", "dac"])
def test_checkpoint_resume_continue_equals_uninterrupted(algorithm, tmp_path, monkeypatch):
    demos = make_demo_npz(tmp_path) if algorithm == "dac" else ""
    extra = {"rnd_epochs": 2} if algorithm == "dac" else {}
    full = InProcessTrainer(tiny_run(400, algorithm=algorithm, demos=demos, algo=extra))
    full.train()
    ckpt = tmp_path / "ckpt"
    first = InProcessTrainer(
        tiny_run(400, algorithm=algorithm, demos=demos, algo=extra, checkpoint_dir=str(ckpt), checkpoint_interval=10**9)
    )
    first.train(steps=230)  # stops mid-episode, between evaluations
    assert first.loop.env_step == 230 and (ckpt / "state.json").exists()
    del first
    fits = []
    monkeypatch.setattr(RNDSupport, "fit", lambda *a, **k: fits.append(1) or [])
    resumed = InProcessTrainer(
        tiny_run(400, algorithm=algorithm, demos=demos, algo=extra, checkpoint_dir=str(ckpt), checkpoint_interval=10**9)
    )
    assert fits == []  # the support estimate comes from the checkpoint, not from a second fit
    assert resumed.loop.env_step == 230
    resumed.train()
    assert all(torch.equal(x, y) for x, y in zip(params(full), params(resumed)))
    assert [e.returns for e in full.evaluations] == [e.returns for e in resumed.evaluations]
    assert resumed.core.update_steps == full.core.update_steps


def test_resumed_run_rewrites_the_rows_its_killed_predecessor_wrote_after_the_checkpoint(tmp_path):
    from dac_ros.run.evaluation import EvaluationRecord, append_csv, read_csv

    full = InProcessTrainer(tiny_run(450))
    full.train()
    results, ckpt, kept = tmp_path / "results.csv", tmp_path / "ckpt", tmp_path / "kept"
    other = EvaluationRecord("InvertedPendulum-v5", "sac", 99, 450, 1, [1.0], "x")  # another run's row
    append_csv(results, other)
    run = tiny_run(450, results=str(results), checkpoint_dir=str(ckpt), checkpoint_interval=10**9)
    first = InProcessTrainer(run)
    first.train(steps=200)  # evaluated at 150, checkpointed at 200
    shutil.copytree(ckpt, kept)
    first.train()  # writes the rows at 300 and 450, then is "killed": its later checkpoint is lost
    del first
    shutil.rmtree(ckpt)
    shutil.copytree(kept, ckpt)
    assert [r.env_step for r in read_csv(results) if r.seed == 7] == [150, 300, 450]
    resumed = InProcessTrainer(run)
    assert [r.env_step for r in read_csv(results) if r.seed == 7] == [150]  # the lost future is gone
    resumed.train()
    rows = read_csv(results)
    assert [(r.seed, r.env_step) for r in rows] == [(99, 450), (7, 150), (7, 300), (7, 450)]
    assert [r.returns for r in rows[1:]] == [e.returns for e in full.evaluations]


def test_resumed_run_writes_back_the_rows_a_lost_results_file_held(tmp_path):
    from dac_ros.run.evaluation import read_csv

    full = InProcessTrainer(tiny_run(450))
    full.train()
    results, ckpt = tmp_path / "results.csv", tmp_path / "ckpt"
    run = tiny_run(450, results=str(results), checkpoint_dir=str(ckpt), checkpoint_interval=10**9)
    first = InProcessTrainer(run)
    first.train(steps=350)  # evaluated at 150 and 300, checkpointed at 350
    del first
    results.unlink()  # the results file is lost (a new work tree); the checkpoint survived
    InProcessTrainer(run).train()
    rows = read_csv(results)
    assert [r.env_step for r in rows] == [150, 300, 450]
    assert [r.returns for r in rows] == [e.returns for e in full.evaluations]


def test_request_stop_ends_only_the_running_train_call_and_the_run_continues_unchanged():
    full = InProcessTrainer(tiny_run(300))
    full.train()
    stops = []

    def stop_once(e):
        if not stops:
            stops.append(e.env_step)
            stopped.request_stop()

    class StopOnce(RunHooks):
        def on_evaluation(self, record):
            stop_once(record)

    stopped = InProcessTrainer(tiny_run(300), hooks=[StopOnce()])
    stopped.train()
    assert stops == [150] and stopped.loop.env_step == 150  # ended right after the first evaluation
    stopped.train()  # a later call is not ended by the earlier request
    assert stopped.loop.env_step == 300
    assert all(torch.equal(x, y) for x, y in zip(params(full), params(stopped)))
    assert [e.returns for e in full.evaluations] == [e.returns for e in stopped.evaluations]


def test_checkpoint_for_another_algorithm_is_refused(tmp_path):
    t = InProcessTrainer(tiny_run(150, checkpoint_dir=str(tmp_path / "c")))
    t.train()
    from dac_ros.run.checkpoint import CheckpointError

    with pytest.raises(CheckpointError, match="sac/InvertedPendulum-v5"):
        InProcessTrainer(
            tiny_run(150, algorithm="dac", demos=make_demo_npz(tmp_path), checkpoint_dir=str(tmp_path / "c"))
        )


def test_actor_refuses_weights_of_another_architecture_and_keeps_its_policy():
    t = InProcessTrainer(tiny_run(10))
    w = t.core.weights()
    w.version = 99
    other = TrainingCore(
        EnvSpec(4, 1, [-3.0], [3.0], "InvertedPendulum-v5"), "sac", algo_config=t.algo_cfg.__class__(hidden=(16, 16))
    )
    bad = other.weights()
    bad.version = 100
    before = [p.clone() for p in t.actor.policy.parameters()]
    with pytest.raises(WeightsError, match="architecture"):
        t.actor.load_weights(bad)
    assert all(torch.equal(a, b) for a, b in zip(before, t.actor.policy.parameters()))
    bad_task = t.core.weights()
    bad_task.task, bad_task.version = "Hopper-v5", 101
    with pytest.raises(WeightsError, match="task"):
        t.actor.load_weights(bad_task)
    nan = t.core.weights()
    nan.version, nan.data = 102, nan.data.copy()
    nan.data[5] = np.nan
    with pytest.raises(WeightsError, match="non-finite"):
        t.actor.load_weights(nan)
    t.actor.load_weights(w)
    assert t.actor.version == 99


def make_demo_npz(tmp_path) -> str:
    """A small demonstration set for InvertedPendulum-v5 from a scripted stabilising controller."""
    from dac_ros.run.demos import save_npz
    from dac_ros.types import Demonstrations

    path = tmp_path / "demos.npz"
    if path.exists():
        return str(path)
    env = make_env("InvertedPendulum-v5", 10)
    obs_l, act_l, nxt_l, rew_l, done_l, ep_l = [], [], [], [], [], []
    returns = {}
    for ep in range(3):
        obs, _ = env.reset(seed=ep)
        total = 0.0
        for _ in range(60):
            action = np.clip(np.array([2.0 * obs[1] + 0.5 * obs[3] + 0.1 * obs[0]], np.float32), -3, 3)
            nxt, r, term, trunc, info = env.step(action)
            obs_l.append(obs), act_l.append(action), nxt_l.append(nxt), rew_l.append(r)
            done_l.append(float(term)), ep_l.append(ep)
            total += info["true_reward"]
            obs = nxt
            if term or trunc:
                break
        returns[ep] = total
    save_npz(
        path,
        Demonstrations(
            np.array(obs_l, np.float32),
            np.array(act_l, np.float32),
            np.array(nxt_l, np.float32),
            np.array(rew_l, np.float32),
            np.array(done_l, np.float32),
            np.array(ep_l),
            returns,
        ),
    )
    return str(path)


def test_a_save_killed_between_its_renames_leaves_the_previous_checkpoint_in_use(tmp_path):
    from dac_ros.run.checkpoint import checkpoint_exists, load_checkpoint, save_checkpoint

    path = tmp_path / "ckpt"
    save_checkpoint(path, {"x": torch.ones(2)}, {"step": 1})
    path.rename(tmp_path / "ckpt.old")  # where a kill after the first rename leaves it
    assert checkpoint_exists(path)
    tensors, state = load_checkpoint(path)
    assert state == {"step": 1} and torch.equal(tensors["x"], torch.ones(2))
    save_checkpoint(path, {"x": torch.zeros(2)}, {"step": 2})
    assert load_checkpoint(path)[1] == {"step": 2} and not (tmp_path / "ckpt.old").exists()


def test_a_non_mujoco_sim_refuses_a_checkpoint_by_name():
    from dac_ros.run.simloop import SimLoop

    loop = SimLoop("Pendulum-v1", total_steps=10, warmup_steps=10, eval_episodes=0)
    with pytest.raises(ValueError, match="Pendulum-v1: only MuJoCo environments can be checkpointed"):
        loop.state_dict()


def test_unpack_checks_a_new_layout_again_and_every_blob_after_a_checked_one():
    """unpack_into parses and checks a layout once per module; what it skips after that cannot let a bad
    blob through: a different layout is checked again, and size and finiteness are checked on every blob."""
    import json

    from dac_ros.algos.common.networks import TanhGaussianPolicy
    from dac_ros.weights import pack_module, unpack_into

    arch = {"kind": "TanhGaussianPolicy", "obs_dim": 4, "act_dim": 1, "hidden": [8, 8]}
    src = TanhGaussianPolicy(4, 1, (8, 8), -np.ones(1), np.ones(1))
    dst = TanhGaussianPolicy(4, 1, (8, 8), -np.ones(1), np.ones(1))
    layout, data = pack_module(src, arch)
    unpack_into(dst, arch, layout, data)
    assert all(torch.equal(a, b) for a, b in zip(src.state_dict().values(), dst.state_dict().values()))
    before = [v.clone() for v in dst.state_dict().values()]
    spec = json.loads(layout)
    matrix = next(t for t in spec["tensors"] if len(t["shape"]) == 2 and t["shape"][0] != t["shape"][1])
    matrix["shape"] = matrix["shape"][::-1]  # same size, other shape
    with pytest.raises(WeightsError, match="has shape"):
        unpack_into(dst, arch, json.dumps(spec), data * 2)
    with pytest.raises(WeightsError, match="floats"):
        unpack_into(dst, arch, layout, data[:-1])
    bad = data.copy()
    bad[3] = np.inf
    with pytest.raises(WeightsError, match="non-finite value at flat index 3"):
        unpack_into(dst, arch, layout, bad)
    with pytest.raises(WeightsError, match="architecture"):
        unpack_into(dst, {**arch, "hidden": [8, 9]}, layout, data)
    assert all(torch.equal(a, b) for a, b in zip(before, dst.state_dict().values()))  # unchanged by every refusal
    frozen = (data * 3).copy()
    frozen.flags.writeable = False  # as a blob straight from a message buffer
    unpack_into(dst, arch, layout, frozen)
    loaded = torch.cat([v.reshape(-1) for v in dst.state_dict().values()])
    assert torch.equal(loaded, torch.from_numpy(frozen.copy()))
