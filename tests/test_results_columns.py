"""Each results row names the machine and the precision it was computed with (a row's bits reproduce only on the
same kind of CPU), and a results file written before those columns existed is upgraded, not corrupted."""

from __future__ import annotations

import csv

from dac_ros.config import RunConfig
from dac_ros.machine import cpu_flags, cpu_model
from dac_ros.run.evaluation import CSV_FIELDS, EvaluationRecord, append_csv, machine_label, read_csv
from dac_ros.run.trainer import InProcessTrainer

OLD_FIELDS = [
    "task",
    "algorithm",
    "seed",
    "env_step",
    "policy_version",
    "mean_return",
    "std_return",
    "returns",
    "commit",
]


def test_an_old_results_file_gains_the_new_columns_and_keeps_its_rows(tmp_path):
    path = tmp_path / "results.csv"
    with path.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=OLD_FIELDS)
        w.writeheader()
        w.writerow(
            {
                "task": "Hopper-v5",
                "algorithm": "dac",
                "seed": 0,
                "env_step": 10000,
                "policy_version": 5002,
                "mean_return": 1.5,
                "std_return": 0.5,
                "returns": "[1.0, 2.0]",
                "commit": "abc",
            }
        )
    append_csv(path, EvaluationRecord("Hopper-v5", "dac", 0, 20000, 15002, [3.0], "def", "m1", "bf16"))
    with path.open(newline="") as f:
        reader = csv.DictReader(f)
        rows = list(reader)
        assert reader.fieldnames == CSV_FIELDS
    assert [r["env_step"] for r in rows] == ["10000", "20000"]
    assert (rows[0]["machine"], rows[0]["precision"], rows[0]["returns"]) == ("", "", "[1.0, 2.0]")
    back = read_csv(path)
    assert (back[1].machine, back[1].precision, back[1].returns) == ("m1", "bf16", [3.0])


def test_a_runs_rows_carry_its_machine_and_precision(tmp_path):
    results = tmp_path / "r.csv"
    run = RunConfig(
        task="Pendulum-v1",
        algorithm="sac",
        total_steps=300,
        eval_interval=300,
        eval_episodes=1,
        results=str(results),
        algo={"hidden": (16, 16), "warmup_steps": 100, "batch_size": 32, "device": "cpu", "compile": False},
    )
    InProcessTrainer(run).train()
    (row,) = read_csv(results)
    assert row.precision == "fp32"
    assert row.machine == machine_label() and row.machine.startswith(cpu_model())
    assert all(f in row.machine.split(" | ")[1].split() for f in ("avx2", "avx512f") if f in cpu_flags())
