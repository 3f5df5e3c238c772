"""Expert selection (dac_ros.experiments.experts): each evaluation point is measured by the return of sampled-action
episodes, as the demonstration bags record them, and the checkpoint closest to Table 1 is kept."""

from __future__ import annotations

import json

import pytest

from dac_ros.config import task_spec
from dac_ros.experiments.experts import sampled_returns, train_expert
from dac_ros.run.evaluation import read_csv
from dac_ros.run.trainer import InProcessTrainer

TASK = "InvertedPendulum-v5"


def tiny_expert(tmp_path, steps=600, **kw):
    # all warm-up (no update yet): the selection logic runs on one evaluation point per 300 steps, in seconds
    return train_expert(
        TASK,
        tmp_path,
        steps=steps,
        hidden=(16, 16),
        eval_episodes=2,
        progress=False,
        eval_interval=300,
        select_episodes=3,
        **kw,
    )


def test_sampled_selection_keeps_the_evaluation_point_closest_to_table1(tmp_path):
    best = tiny_expert(tmp_path)
    rows = read_csv(tmp_path / "sampled_evaluations.csv")
    assert [r.env_step for r in rows] == [300, 600] and all(len(r.returns) == 3 for r in rows)
    target = task_spec(TASK).demo_quality
    closest = min(rows, key=lambda r: abs(r.mean_return - target))
    on_disk = json.loads((tmp_path / "best.json").read_text())
    assert on_disk == best
    assert best["select"] == "sampled" and best["env_step"] == closest.env_step
    assert best["sampled_returns"] == closest.returns
    assert best["gap"] == pytest.approx(abs(closest.mean_return - target))
    deterministic = {r.env_step: r for r in read_csv(tmp_path / "evaluations.csv")}
    assert best["mean_return"] == pytest.approx(deterministic[best["env_step"]].mean_return)


def test_sampled_returns_are_reproducible_and_sample_the_policy():
    from dac_ros.config import RunConfig

    trainer = InProcessTrainer(
        RunConfig(task=TASK, algorithm="sac", total_steps=1, reward_delay=1, algo={"hidden": (16, 16)})
    )
    weights = trainer.core.weights()
    a, b = sampled_returns(TASK, weights, 4), sampled_returns(TASK, weights, 4)
    assert a == b and len(a) == 4
    assert sampled_returns(TASK, weights, 4, seed=7) != a  # other seeds, other episodes


def test_a_best_chosen_by_another_measure_is_chosen_anew(tmp_path, capsys):
    tiny_expert(tmp_path, select="deterministic")
    assert json.loads((tmp_path / "best.json").read_text())["select"] == "deterministic"
    assert not (tmp_path / "sampled_evaluations.csv").exists()
    tiny_expert(tmp_path, steps=900)  # resumes at 600, one more evaluation point
    assert "choosing anew by the sampled one" in capsys.readouterr().out
    best = json.loads((tmp_path / "best.json").read_text())
    assert best["select"] == "sampled" and best["env_step"] == 900


def test_unknown_selection_is_refused(tmp_path):
    with pytest.raises(ValueError, match="select must be 'sampled' or 'deterministic'"):
        tiny_expert(tmp_path, select="median")
