"""The results writer (RunSession.record_evaluation): each evaluation step of a run stands once in its
results CSV. A learner restarted without a checkpoint is sent the sim's logged evaluations again: identical,
they are not written twice; a different row for a step the file holds is refused, and the run says so."""

from __future__ import annotations

import pytest

from dac_ros.config import RunConfig
from dac_ros.envs import env_spec
from dac_ros.run.evaluation import EvaluationRecord, append_csv, read_csv
from dac_ros.run.session import ResultsConflict, RunSession

TASK = "InvertedPendulum-v5"


def session(results, seed: int = 7) -> RunSession:
    run = RunConfig(
        task=TASK,
        algorithm="sac",
        seed=seed,
        total_steps=300,
        eval_interval=100,
        eval_episodes=2,
        results=str(results),
        algo={"hidden": (8, 8), "batch_size": 8, "warmup_steps": 10},
    )
    return RunSession(run, env_spec(TASK), log=lambda m: None)


def row(step: int, returns=(10.0, 12.5), version: int = 3, seed: int = 7, commit: str = "abc") -> EvaluationRecord:
    return EvaluationRecord(TASK, "sac", seed, step, version, list(returns), commit)


def test_a_re_sent_identical_evaluation_is_not_written_twice(tmp_path):
    results = tmp_path / "results.csv"
    first = session(results)
    assert first.record_evaluation(row(100)) and first.record_evaluation(row(200))
    second = session(results)  # restarted without a checkpoint: it knows nothing of the rows
    assert second.record_evaluation(row(100, commit="other")) and second.record_evaluation(row(200))
    assert second.record_evaluation(row(300))
    assert not second.record_evaluation(row(300))  # re-sent to this session: nothing
    assert [r.env_step for r in read_csv(results)] == [100, 200, 300]
    assert second.deduplicated == [100, 200] and second.results_problems() == ""
    assert sorted(second.evaluated_steps) == [100, 200, 300]


def test_a_different_row_for_a_held_step_is_refused_and_reported(tmp_path):
    results = tmp_path / "results.csv"
    append_csv(results, row(100))
    append_csv(results, row(100, seed=8, returns=(1.0,)))  # another run's row for the same step: no conflict
    s = session(results)
    with pytest.raises(ResultsConflict, match="already holds a different row for step 100"):
        s.record_evaluation(row(100, returns=(99.0,)))
    assert s.record_evaluation(row(200))
    assert [(r.seed, r.env_step, r.returns) for r in read_csv(results)] == [
        (7, 100, [10.0, 12.5]),
        (8, 100, [1.0]),
        (7, 200, [10.0, 12.5]),
    ]
    assert s.conflicts == [100] and "1 evaluation(s) refused (step(s) 100)" in s.results_problems()
    assert 100 in s.evaluated_steps  # the file's row stands for it: the run can still finish


def test_a_file_that_holds_a_step_twice_is_reported(tmp_path):
    results = tmp_path / "results.csv"
    for _ in range(2):
        append_csv(results, row(100))
    s = session(results)
    assert s.record_evaluation(row(100))
    assert len(read_csv(results)) == 2  # not a third time
    assert "holds step(s) 100 twice" in s.results_problems()
