"""The learner's statistics CSV (RunConfig.train_stats, dac_ros/run/train_stats.py): window means of what the updates
report, each window once through a kill and a resume, per seed in an ensemble, read back for the plots."""

from __future__ import annotations

import csv
import shutil

import pytest
import torch
from test_training import make_demo_npz, tiny_run

from dac_ros.run.train_stats import STATS_FIELDS, TrainStats, read_train_stats
from dac_ros.run.trainer import InProcessTrainer


def rows(path) -> list[dict]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def test_window_means_of_tensor_and_float_stats(tmp_path):
    path = tmp_path / "s.csv"
    ts = TrainStats(path, "Hopper-v5", "dac", 3, interval=10, commit="abc")
    written = [ts.add({"loss/q": torch.tensor(float(step)), "alpha": 0.5}, step, step - 4) for step in range(5, 21)]
    assert written == [step in (10, 20) for step in range(5, 21)]
    got = rows(path)
    assert list(got[0]) == STATS_FIELDS
    assert [(r["env_step"], r["stat"], r["updates"]) for r in got] == [
        ("10", "alpha", "6"),
        ("10", "loss/q", "6"),
        ("20", "alpha", "10"),
        ("20", "loss/q", "10"),
    ]
    assert float(got[1]["mean"]) == pytest.approx(sum(range(5, 11)) / 6)  # steps 5..10
    assert float(got[3]["mean"]) == pytest.approx(sum(range(11, 21)) / 10)
    assert {r["commit"] for r in got} == {"abc"} and {r["seed"] for r in got} == {"3"}
    steps, means = read_train_stats(path)["loss/q"]
    assert steps.tolist() == [10, 20] and means.tolist() == pytest.approx([7.5, 15.5])
    with pytest.raises(ValueError, match="train_stats_interval"):
        TrainStats(path, "Hopper-v5", "dac", 0, interval=0)


def test_bad_train_stats_file_is_named(tmp_path):
    bad = tmp_path / "bad.csv"
    bad.write_text("env_step,stat,mean\n10,loss/q,1.0\nten,loss/q,2.0\n")
    with pytest.raises(ValueError, match=r"bad\.csv:3"):
        read_train_stats(bad)
    (tmp_path / "other.csv").write_text("a,b\n1,2\n")
    with pytest.raises(ValueError, match="not a train-stats CSV"):
        read_train_stats(tmp_path / "other.csv")


@pytest.mark.parametrize("algorithm", ["sac", "dac"])
def test_a_run_writes_its_algorithms_statistics_every_window(algorithm, tmp_path):
    demos = make_demo_npz(tmp_path) if algorithm == "dac" else ""
    path = tmp_path / "train.csv"
    run = tiny_run(
        400,
        algorithm=algorithm,
        demos=demos,
        train_stats=str(path),
        train_stats_interval=100,
        algo={"rnd_epochs": 2} if algorithm == "dac" else {},
    )
    InProcessTrainer(run).train()
    stats = read_train_stats(path)
    want = {
        "sac": {"loss/q", "loss/policy", "alpha", "entropy"},
        "dac": {"loss/q", "loss/policy", "loss/v", "support/replay", "kl_reward", "policy/log_std"},
    }[algorithm]
    assert want <= set(stats)
    for k in want:  # warm-up is 100 steps: the updates start at step 100, the first window ends at 100
        assert stats[k][0].tolist() == [100, 200, 300, 400]
    got = rows(path)
    assert {r["updates"] for r in got if r["env_step"] != "100"} == {"100"}
    if algorithm == "dac":
        assert all(0.0 <= m <= 1.0 for m in stats["support/replay"][1])


def test_killed_and_resumed_run_has_each_window_once_as_the_uninterrupted_run(tmp_path):
    full_path = tmp_path / "full.csv"
    InProcessTrainer(tiny_run(450, train_stats=str(full_path), train_stats_interval=50)).train()
    path, ckpt, kept = tmp_path / "part.csv", tmp_path / "ckpt", tmp_path / "kept"
    run = tiny_run(
        450, train_stats=str(path), train_stats_interval=50, checkpoint_dir=str(ckpt), checkpoint_interval=10**9
    )
    first = InProcessTrainer(run)
    first.train(steps=200)  # checkpointed at 200
    shutil.copytree(ckpt, kept)
    first.train(steps=130)  # rows to 300 written, then "killed" mid-window: its later checkpoint is lost
    del first
    shutil.rmtree(ckpt)
    shutil.copytree(kept, ckpt)
    InProcessTrainer(run).train()
    strip = [{k: v for k, v in r.items() if k != "commit"} for r in rows(path)]
    assert strip == [{k: v for k, v in r.items() if k != "commit"} for r in rows(full_path)]
    assert sorted({int(r["env_step"]) for r in strip}) == list(range(100, 451, 50))


def test_each_seed_of_an_ensemble_writes_its_own_statistics(tmp_path):
    from dac_ros.run.ensemble import EnsembleTrainer

    run = tiny_run(300, train_stats=str(tmp_path / "train_{seed}.csv"), train_stats_interval=100)
    EnsembleTrainer(run, [2, 5]).train()
    a, b = (read_train_stats(tmp_path / f"train_{s}.csv") for s in (2, 5))
    assert {r["seed"] for r in rows(tmp_path / "train_5.csv")} == {"5"}
    assert a["loss/q"][0].tolist() == b["loss/q"][0].tolist() == [100, 200, 300]
    assert a["loss/q"][1].tolist() != b["loss/q"][1].tolist()  # each seed its own slice, not the ensemble's sum
    alone = tmp_path / "alone.csv"
    InProcessTrainer(tiny_run(300, seed=5, train_stats=str(alone), train_stats_interval=100)).train()
    # the first window is the first update, on the same warm-up replay: equal up to float rounding (later ones
    # drift apart with the episodes, as test_ensemble's run-level test records)
    assert read_train_stats(alone)["loss/q"][1][0] == pytest.approx(b["loss/q"][1][0], rel=1e-4)
