"""Many seeds in one process (docs/algorithm.md, "Many seeds in one process"): seed s trained inside an
ensemble of SAC or DAC matches seed s trained alone, and its state is a single-seed state.

Why not bit for bit against a run alone: a run alone computes each layer with nn.Linear (addmm against the
transposed weight), an ensemble with one baddbmm over [E, in, out]; the two kernels accumulate some products
in another order (seen here: the weight gradient of the 5-wide input layer, and the forward of the 4-wide
policy head), so they differ in the last bits of float32 from the first update on. What does hold exactly,
and is tested: a seed's trajectory inside an ensemble does not depend on the other members (the same seed in
ensembles of other sizes and companions is bit-identical), and everything else matches alone exactly: the
initial weights, the replay and demonstration draws, the policy noise, the fitted RND support estimate."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from dac_ros.algos import DAC, SAC
from dac_ros.config import DACConfig, SACConfig
from dac_ros.envs import EnvSpec
from dac_ros.types import Demonstrations

OBS, ACT, B, UPDATES = 5, 2, 16, 300
SPEC = EnvSpec(OBS, ACT, -np.ones(ACT), np.ones(ACT))
RTOL, FLOOR = 1e-4, 1e-2
"""Tolerance on each loss over UPDATES updates, relative to max(|loss|, FLOOR): a loss that crosses zero (DAC's
policy loss: 2.6e-4 at one update, 1.9e-8 apart) is held to 1e-6 absolute, not to a relative error there
(seen: 1.1e-4 relative to that loss itself; below 2e-6 by this measure)."""


def make(algorithm: str, **kw):
    if algorithm == "sac":
        return SAC(SPEC, SACConfig(hidden=(32, 32), batch_size=B, warmup_steps=0, device="cpu"), **kw)
    cfg = DACConfig(
        hidden=(32, 32),
        disc_hidden=(16, 16),
        rnd_hidden=(16, 16),
        batch_size=B,
        warmup_steps=0,
        rnd_epochs=3,
        device="cpu",
        alpha=2.0,
        mu=10.0,
        M=1.5,
    )
    return DAC(SPEC, cfg, **kw)


def demos(seed: int) -> Demonstrations:
    rng = np.random.default_rng(50 + seed)
    n = 64
    return Demonstrations(
        rng.normal(size=(n, OBS)).astype(np.float32),
        rng.uniform(-1, 1, (n, ACT)).astype(np.float32),
        rng.normal(size=(n, OBS)).astype(np.float32),
        np.zeros(n, np.float32),
        np.zeros(n, np.float32),
        np.repeat(np.arange(4), n // 4),
    )


def prepare(algo, e: int, seed: int) -> None:
    """Seed `seed`'s own replay (200 hand-made transitions) and, for DAC, its own demonstration set."""
    rng = np.random.default_rng(100 + seed)
    for _ in range(200):
        algo.replays[e].add(
            rng.normal(size=OBS), rng.uniform(-1, 1, ACT), rng.normal(), rng.normal(size=OBS), rng.random() < 0.1
        )
    if isinstance(algo, DAC):
        algo.set_demonstrations(demos(seed), member=e) if algo.n_seeds > 1 else algo.set_demonstrations(demos(seed))


LOSSES = {
    "sac": ("loss/q", "loss/policy", "alpha", "entropy"),
    "dac": ("loss/q", "loss/policy", "loss/v", "loss/discriminator", "kl_reward", "support/replay"),
}


@pytest.mark.parametrize("algorithm", ["sac", "dac"])
def test_seed_in_ensemble_matches_seed_alone(algorithm):
    seeds = [0, 3, 1]
    ens = make(algorithm, seeds=seeds)
    alone = [make(algorithm, seed=s) for s in seeds]
    for e, s in enumerate(seeds):
        prepare(ens, e, s)
        prepare(alone[e], 0, s)
        # exact before any update: initial networks (the RND predictor after its per-seed fit of Eq. 14)
        mine, theirs = ens.member_state_dict(e)[0], alone[e].state_dict()[0]
        assert set(mine) == set(theirs)
        for k, v in theirs.items():  # exact; NaN where neither has scored a row yet (replay.score)
            torch.testing.assert_close(mine[k], v, rtol=0, atol=0, equal_nan=True, msg=k)
    worst = 0.0
    for _ in range(UPDATES):
        stats = ens.update()
        for e in range(len(seeds)):
            ref = alone[e].update()
            for k in LOSSES[algorithm]:
                assert stats[k].shape == (len(seeds),)
                a, b = float(stats[k][e]), float(ref[k])
                worst = max(worst, abs(a - b) / max(abs(b), FLOOR))
    assert worst < RTOL, worst
    # the seeds really differ from each other (not one seed copied E times)
    assert float(stats["loss/q"][0]) != float(stats["loss/q"][1])


@pytest.mark.parametrize("algorithm", ["sac", "dac"])
def test_seed_trajectory_does_not_depend_on_its_companions_bit_for_bit(algorithm):
    big, small = make(algorithm, seeds=[0, 3, 1]), make(algorithm, seeds=[3, 9])
    for algo in (big, small):
        for e, s in enumerate(algo.seeds):
            prepare(algo, e, s)
    for _ in range(100):
        a, b = big.update(), small.update()
        for k in a:
            assert torch.equal(a[k][1], b[k][0]), k
    mine, theirs = big.member_state_dict(1)[0], small.member_state_dict(0)[0]
    assert set(mine) == set(theirs) and all(torch.equal(mine[k], theirs[k]) for k in mine)


@pytest.mark.parametrize("algorithm", ["sac", "dac"])
def test_member_state_round_trips_through_a_single_seed_run(algorithm):
    """Seed e's state is a single-seed state: a run alone loads it and continues as the member does (to the
    kernel tolerance), and the ensemble loads it back into slice e exactly."""
    ens = make(algorithm, seeds=[2, 4])
    for e, s in enumerate(ens.seeds):
        prepare(ens, e, s)
    for _ in range(20):
        ens.update()
    tensors, meta = ens.member_state_dict(1)
    alone = make(algorithm, seed=4)
    alone.load_state_dict(tensors, meta)
    a, b = ens.update(), alone.update()
    for k in LOSSES[algorithm]:
        assert abs(float(a[k][1]) - float(b[k])) <= RTOL * max(abs(float(b[k])), 1e-6), k
    # back: a fresh ensemble restored from both members' states continues exactly as the original
    states = [ens.member_state_dict(e) for e in range(2)]
    again = make(algorithm, seeds=[2, 4])
    for e, (t, m) in enumerate(states):
        again.load_member_state_dict(e, t, m)
    for _ in range(5):
        x, y = ens.update(), again.update()
        assert all(torch.equal(x[k], y[k]) for k in x)


def test_ensemble_refusals_name_the_problem():
    with pytest.raises(ValueError, match="distinct"):
        make("sac", seeds=[1, 1])
    with pytest.raises(RuntimeError, match="member_state_dict"):
        make("sac", seeds=[0, 1]).state_dict()


# ---- the in-process trainer: dac-train --seeds -------------------------------------------------------------


def ensemble_run(steps: int, tmp_path, algorithm: str = "sac", **kw):
    from dac_ros.config import RunConfig

    algo = {"warmup_steps": 100, "hidden": (32, 32), "batch_size": 32, "replay_size": 10_000}
    if algorithm == "dac":
        from test_training import make_demo_npz

        kw["demos"] = make_demo_npz(tmp_path)
        algo["rnd_epochs"] = 2
    return RunConfig(
        task="InvertedPendulum-v5",
        algorithm=algorithm,
        total_steps=steps,
        eval_interval=150,
        eval_episodes=2,
        reward_delay=10,
        algo=algo,
        **kw,
    )


def csv_rows(path) -> list[dict]:
    import csv

    with open(path, newline="") as f:
        return list(csv.DictReader(f))


@pytest.mark.parametrize("algorithm", ["sac", "dac"])
def test_two_seed_ensemble_run_writes_each_seeds_csv_as_its_run_alone(algorithm, tmp_path):
    from dac_ros.run.ensemble import EnsembleTrainer
    from dac_ros.run.trainer import InProcessTrainer

    run = ensemble_run(320, tmp_path, algorithm, results=str(tmp_path / "ens_{seed}.csv"))
    ens = EnsembleTrainer(run, [0, 1])
    ens.train()
    import dataclasses

    alone = InProcessTrainer(dataclasses.replace(run, seed=1, results=str(tmp_path / "alone_1.csv")))
    alone.train()
    mine, theirs = csv_rows(tmp_path / "ens_1.csv"), csv_rows(tmp_path / "alone_1.csv")
    assert csv_rows(tmp_path / "ens_0.csv") and list(mine[0]) == list(theirs[0])  # both written, same columns
    assert [r["env_step"] for r in mine] == [r["env_step"] for r in theirs] == ["150", "300", "320"]
    for a, b in zip(mine, theirs):
        assert a["seed"] == b["seed"] == "1" and a["policy_version"] == b["policy_version"]
        assert len(json_list(a["returns"])) == len(json_list(b["returns"])) == 2
    # close, not equal: the policies differ in the last bits (module docstring), and an InvertedPendulum
    # episode's return is its length, which such a difference can move by a step. Compared at the first
    # evaluation (50 updates in): by the last one the difference has compounded through 170 more updates and
    # the episodes they collected (seen: equal at 150 steps, 23 vs 22 at 320 on an AMD EPYC, 23 vs 26 on an
    # Intel Xeon with AVX-512); test_seed_in_ensemble_matches_seed_alone holds the losses to a tight tolerance.
    assert np.allclose(json_list(mine[0]["returns"]), json_list(theirs[0]["returns"]), rtol=0.1), (mine, theirs)
    assert ens.members[1].core.update_steps == alone.core.update_steps == 221


def json_list(text: str) -> list[float]:
    import json

    return json.loads(text)


def test_ensemble_run_stopped_and_resumed_continues_exactly(tmp_path):
    from dac_ros.run.ensemble import EnsembleTrainer

    full = EnsembleTrainer(ensemble_run(400, tmp_path, results=str(tmp_path / "full.csv")), [2, 5])
    full.train()
    run = ensemble_run(
        400,
        tmp_path,
        results=str(tmp_path / "part.csv"),
        checkpoint_dir=str(tmp_path / "ckpt"),
        checkpoint_interval=10**9,
    )
    first = EnsembleTrainer(run, [2, 5])
    first.train(steps=230)
    assert (tmp_path / "ckpt_s2" / "state.json").exists() and (tmp_path / "ckpt_s5" / "state.json").exists()
    del first
    resumed = EnsembleTrainer(run, [2, 5])
    assert resumed.members[1].loop.env_step == 230
    resumed.train()
    for s in (2, 5):
        assert csv_rows(tmp_path / f"full_s{s}.csv") == csv_rows(tmp_path / f"part_s{s}.csv")
    for e in range(2):
        a, b = full.algo.member_state_dict(e)[0], resumed.algo.member_state_dict(e)[0]
        assert all(torch.equal(a[k], b[k]) for k in a)


def test_seeds_flag_parsing_and_refusals(tmp_path):
    from dac_ros.fields import parse_seeds
    from dac_ros.run.ensemble import EnsembleTrainer, seed_path

    assert parse_seeds("0-4") == [0, 1, 2, 3, 4] and parse_seeds("0,2,5") == [0, 2, 5]
    assert parse_seeds("0-1,7") == [0, 1, 7]
    for bad in ("", "3-1", "1,1", "a"):
        with pytest.raises(ValueError, match="--seeds"):
            parse_seeds(bad)
    assert seed_path("runs/x.csv", 3, 2) == "runs/x_s3.csv" and seed_path("r/{seed}/x.csv", 3, 2) == "r/3/x.csv"
    with pytest.raises(ValueError, match="ddpgfd trains one seed per process"):
        EnsembleTrainer(ensemble_run(10, tmp_path, algorithm="ddpgfd"), [0, 1])


@pytest.mark.parametrize("algorithm", ["sac", "dac"])
def test_member_policy_blob_is_the_skeletons_exactly(algorithm):
    """member_policy_state writes seed e's slices straight into the blob; it equals packing seed e's policy as
    a single-seed module, byte for byte, also after updates."""
    from dac_ros.weights import pack_module

    ens = make(algorithm, seeds=[3, 4, 9])
    for e, s in enumerate([3, 4, 9]):
        prepare(ens, e, s)
    for _ in range(3):
        ens.update()
    for e in range(3):
        layout, data = ens.member_policy_state(e)
        ref_layout, ref = pack_module(ens.member_module("policy", e), ens.policy_arch())
        assert layout == ref_layout and data.dtype == ref.dtype and data.tobytes() == ref.tobytes()


def test_catch_up_trains_the_seeds_furthest_behind_to_the_next_step_then_stops():
    """Seeds at 20k, 0 and 10k: seed 1 trains 10k alone, then seeds 1 and 2 train 10k together; all end at 20k.
    Seeds at one step train nothing; a seed that falls short is named."""
    from dac_ros.run.ensemble import catch_up

    calls = []
    state = {}  # where each seed's (pretend) checkpoint stands

    def train(seeds, steps):
        calls.append((seeds, steps))
        state.update({s: state[s] + steps for s in seeds})
        return {s: state[s] for s in seeds}

    at = {0: 20_000, 1: 0, 2: 10_000}
    state.update(at)
    result = catch_up(at, train)
    assert calls == [([1], 10_000), ([1, 2], 10_000)]
    assert result == {0: 20_000, 1: 20_000, 2: 20_000} and at == {0: 20_000, 1: 0, 2: 10_000}  # input not changed

    calls.clear()
    state.update({3: 5_000, 4: 5_000})
    assert catch_up({3: 5_000, 4: 5_000}, train) == {3: 5_000, 4: 5_000} and calls == []
    with pytest.raises(RuntimeError, match="seed 1: caught up to step 9000, not 10000"):
        catch_up({0: 10_000, 1: 0}, lambda seeds, steps: {1: 9_000})
