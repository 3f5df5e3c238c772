"""dac-study (experiments/study.py): the plan and its order, the groups of seeds of --ensemble, the summary's numbers
on hand-written CSVs, a group with a seed done and seeds at different checkpoint steps trained without Ray,
and tiny studies under an embedded local Ray that are killed midway and started again (one seed a trial,
and two seeds in one ensemble trial, whose rows are those of `dac-train --seeds`)."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from dac_ros.experiments.driver import experiment_name
from dac_ros.experiments.methods import METHODS as STUDY_METHODS
from dac_ros.experiments.plan import (
    BEGIN,
    END,
    FIRST_ROUND_SEEDS,
    StudyError,
    group_trials,
    parse_seeds,
    plan,
    seed_label,
)
from dac_ros.experiments.report import summary_markdown, train_stats_curves, write_summary
from dac_ros.experiments.study import main
from dac_ros.run.evaluation import EvaluationRecord, append_csv
from dac_ros.run.train_stats import read_train_stats

ROOT = Path(__file__).resolve().parent.parent
TASKS = ("InvertedPendulum-v5",)  # a MuJoCo task: a checkpoint holds the simulator state
METHODS = ("sac", "dac")
N_TRIALS = len(TASKS) * len(METHODS)
STEPS = 1500


# ---- the plan --------------------------------------------------------------------------------------------


def test_seeds_parse_ranges_and_lists_and_reject_garbage():
    assert parse_seeds("0-4") == [0, 1, 2, 3, 4]
    assert parse_seeds("0,2,5-6") == [0, 2, 5, 6]
    for bad in ("", "a", "3-1", "0-", "0,2,5-6,2"):  # a seed twice is refused, as by dac-train --seeds
        with pytest.raises(StudyError, match="--seeds"):
            parse_seeds(bad)


def _plan(tmp_path, order, methods=("dac", "sac", "gail", "dac_no_kl_reward"), seeds=range(5), **kw):
    return plan(
        ["Hopper-v5", "HalfCheetah-v5"],
        list(methods),
        list(seeds),
        200_000,
        tmp_path / "out",
        tmp_path / "state",
        order=order,
        **kw,
    )


def test_a_trial_another_process_trains_is_refused_naming_its_lock(tmp_path):
    from dac_ros.experiments.driver import lock_trial, train_group

    trial = next(t for t in _plan(tmp_path, "seed-major", methods=["sac"], seeds=[0]) if t.task == "Hopper-v5")
    trial.trial_dir.mkdir(parents=True)
    held = lock_trial(trial)  # as another driver's trial would hold it
    with pytest.raises(RuntimeError, match=r"Hopper-v5/sac_s0: another process is training this trial \(lock "):
        train_group([trial])
    assert not Path(trial.results).exists() and not (trial.trial_dir / "starts.json").exists()  # nothing touched
    held.close()
    lock_trial(trial).close()  # free again once the holder lets go


def test_two_drivers_started_in_one_second_get_their_own_experiment():
    """Ray Tune's experiment folder is per driver: the same second on one host (two pids) or on two hosts gives
    different names, each one path component."""
    t = 1_766_000_000.0
    names = {experiment_name(t, "node-a", 100), experiment_name(t, "node-a", 101), experiment_name(t, "node-b", 100)}
    assert len(names) == 3
    odd = experiment_name(t, "my host.example/x", 7)
    assert "/" not in odd and " " not in odd and odd.endswith("_7") and odd.startswith("study_2025")
    assert experiment_name(t, "node-a", 100) == experiment_name(t, "node-a", 100)  # a function of its inputs


def test_seed_major_order_and_ablations_only_on_halfcheetah(tmp_path):
    trials = _plan(tmp_path, "seed-major")
    assert len(trials) == 5 * (3 * 2 + 1)  # the ablation on HalfCheetah-v5 only
    assert [t.seed for t in trials] == sorted(t.seed for t in trials)
    ablation = [t for t in trials if t.method == "dac_no_kl_reward"]
    assert {t.task for t in ablation} == {"HalfCheetah-v5"}
    assert all(t.algorithm == "dac" and t.algo == {"use_kl_reward": False} for t in ablation)
    first = trials[0]
    assert first.results == str((tmp_path / "out/Hopper-v5/dac_s0.csv").resolve())
    assert first.marker == (tmp_path / "state/Hopper-v5/dac_s0/done.json").resolve()
    assert first.demos.endswith("bags/hopper") and Path(first.demos).is_dir()
    assert next(t for t in trials if t.method == "sac").demos == ""  # SAC takes no demonstrations


def test_cheap_first_gives_every_cell_three_seeds_before_a_fourth_and_on_policy_first(tmp_path):
    trials = _plan(tmp_path, "cheap-first")
    seeds = [t.seed for t in trials]
    first_fourth = seeds.index(3)
    assert set(seeds[:first_fourth]) == {0, 1, 2} and len(seeds[:first_fourth]) == 3 * 7
    assert seeds[first_fourth:] == sorted(seeds[first_fourth:])  # then seed 3 in every cell, then seed 4
    head = [t.method for t in trials[:6]]
    assert head == ["gail"] * 6  # on-policy GAIL, 2 tasks x 3 seeds, before any off-policy trial
    rest = [(t.seed, t.method) for t in trials[6:first_fourth]]  # then the off-policy cells seed by seed
    assert rest == sorted(rest, key=lambda sm: sm[0]) and rest[0] == (0, "sac") and rest[-1][0] == 2


def test_variants_run_only_when_named_with_their_override_and_are_not_ranked(tmp_path, capsys):
    from dac_ros.experiments.methods import VARIANTS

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
                str(tmp_path / "o"),
                "--state",
                str(tmp_path / "s"),
            ]
        )
        == 0
    )
    listed = capsys.readouterr().out
    assert "Hopper-v5/dac_s0" in listed and not any(v in listed for v in VARIANTS)
    trials = _plan(tmp_path, "seed-major", methods=["dac", "dac_policy_reg"], seeds=[0])
    variant = next(t for t in trials if t.method == "dac_policy_reg")
    assert variant.algorithm == "dac" and variant.algo == {"policy_reg": 1e-3}
    n1 = _plan(tmp_path, "seed-major", methods=["ddpgfd_n1"], seeds=[0])[0]  # a baseline's variant
    assert n1.algorithm == "ddpgfd" and n1.algo == {"n_step": 1} and n1.results.endswith("ddpgfd_n1_s0.csv")
    out = tmp_path / "study"
    for method, base in (("dac", 10.0), ("sac", 20.0), ("dac_policy_reg", 30.0)):
        _write(out, "Hopper-v5", method, 0, {10_000: base, 20_000: base + 1}, algorithm=method[:3])
    text = summary_markdown(out, budget=20_000, at=(20_000,))
    assert "| Hopper-v5 | DAC + policy_reg 1e-3 (variant) | 31 ± – (1) |" in text  # one seed: no sample std
    rank = next(line for line in text.splitlines() if line.startswith("| Hopper-v5 | 20k |"))
    assert "2 of 2" in rank and "SAC" in rank  # DAC ranked against the Fig. 1 methods only, not the variant


def test_overrides_go_to_the_methods_that_have_the_field_and_bad_ones_are_named(tmp_path):
    trials = _plan(tmp_path, "seed-major", seeds=[0], sets=["hidden=[32,32]", "rnd_epochs=5", "sac:batch_size=64"])
    by = {(t.task, t.method): t.algo for t in trials}
    assert by[("Hopper-v5", "dac")] == {"hidden": (32, 32), "rnd_epochs": 5}
    assert by[("Hopper-v5", "sac")] == {"hidden": (32, 32), "batch_size": 64}
    assert by[("HalfCheetah-v5", "dac_no_kl_reward")] == {"hidden": (32, 32), "rnd_epochs": 5, "use_kl_reward": False}
    with pytest.raises(StudyError, match="no method of the study has such a field"):
        _plan(tmp_path, "seed-major", seeds=[0], sets=["no_such_field=1"])
    with pytest.raises(StudyError, match="ddpgfd"):
        _plan(tmp_path, "seed-major", seeds=[0], sets=["ddpgfd:hidden=[3]"])
    with pytest.raises(StudyError, match="use_kl_reward"):
        _plan(tmp_path, "seed-major", seeds=[0], sets=["dac_no_kl_reward:use_kl_reward=true"])
    with pytest.raises(StudyError, match="unknown"):
        _plan(tmp_path, "seed-major", methods=["dac", "bc"], seeds=[0])
    assert main(["--tasks", "Hopper-v5", "--methods", "sac", "--set", "nope=1", "--dry-run"]) == 2


def test_ensemble_1_is_one_seed_a_trial_in_the_plan_order(tmp_path):
    for order in ("seed-major", "cheap-first"):
        trials = _plan(tmp_path, order)
        groups = group_trials(trials, 1, order)
        assert [g.trials for g in groups] == [(t,) for t in trials]
        assert [g.name for g in groups] == [t.name for t in trials]  # Hopper-v5/dac_s0, as before groups


def _cells_seeds(groups) -> dict[tuple[str, str], list[list[int]]]:
    out: dict[tuple[str, str], list[list[int]]] = {}
    for g in groups:
        out.setdefault((g.task, g.method), []).append(g.seeds)
    return out


def test_groups_of_the_ensemble_methods_only_each_seed_once(tmp_path):
    methods = ("dac", "sac", "gail", "ddpgfd", "dac_no_kl_reward")
    trials = _plan(tmp_path, "seed-major", methods=methods)
    groups = group_trials(trials, 2, "seed-major")
    assert sorted(t.name for g in groups for t in g.trials) == sorted(t.name for t in trials)  # each seed once
    cells = _cells_seeds(groups)
    for (task, method), seeds in cells.items():
        if method in ("gail", "ddpgfd"):  # no ensemble: one seed a trial
            assert seeds == [[0], [1], [2], [3], [4]], (task, method)
        else:
            assert seeds == [[0, 1], [2, 3], [4]], (task, method)
    assert [g.seeds[0] for g in groups] == sorted(g.seeds[0] for g in groups)  # seed-major by first seed
    names = {g.name for g in groups}
    assert {
        "Hopper-v5/dac_s0-1",
        "HalfCheetah-v5/dac_no_kl_reward_s2-3",
        "Hopper-v5/sac_s4",
        "Hopper-v5/gail_s3",
    } <= names
    for g in groups:  # one cell a group, every field but the seed's own shared
        assert {(t.task, t.method, t.algorithm, t.steps, t.demos, tuple(sorted(t.algo.items()))) for t in g.trials} == {
            (
                g.task,
                g.method,
                g.trials[0].algorithm,
                200_000,
                g.trials[0].demos,
                tuple(sorted(g.trials[0].algo.items())),
            )
        }
    with pytest.raises(StudyError, match="--ensemble 0"):
        group_trials(trials, 0)
    assert main(["--tasks", "Hopper-v5", "--methods", "sac", "--ensemble", "0", "--dry-run"]) == 2


@pytest.mark.parametrize(
    "ensemble, expected", [(2, [[0, 1], [2], [3, 4]]), (3, [[0, 1, 2], [3, 4]]), (5, [[0, 1, 2], [3, 4]])]
)
def test_cheap_first_groups_keep_three_seeds_in_every_cell_before_a_fourth(tmp_path, ensemble, expected):
    trials = _plan(tmp_path, "cheap-first")
    groups = group_trials(trials, ensemble, "cheap-first")
    assert {k: v for k, v in _cells_seeds(groups).items() if k[1] != "gail"} == {
        (task, m): expected for task in ("Hopper-v5", "HalfCheetah-v5") for m in ("dac", "sac")
    } | {("HalfCheetah-v5", "dac_no_kl_reward"): expected}
    # before the first group holding a fourth seed, every cell holds its first three
    first_late = next(i for i, g in enumerate(groups) if max(g.seeds) >= FIRST_ROUND_SEEDS)
    early = _cells_seeds(groups[:first_late])
    assert len(early) == 7 and all(sorted(sum(v, [])) == [0, 1, 2] for v in early.values())
    assert all(max(g.seeds) < FIRST_ROUND_SEEDS for g in groups[:first_late])
    head = groups[:6]  # on-policy GAIL first (2 tasks x 3 seeds, one seed a trial)
    assert [(g.method, len(g.seeds)) for g in head] == [("gail", 1)] * 6
    assert groups[6].name == f"Hopper-v5/sac_s{seed_label(expected[0])}"


def test_seed_label():
    assert seed_label([0, 1, 2]) == "0-2" and seed_label([3]) == "3" and seed_label([0, 2, 5, 6]) == "0,2,5-6"


# ---- the summary on hand-written CSVs ---------------------------------------------------------------------


def _write(out: Path, task: str, method: str, seed: int, curve: dict[int, float], algorithm: str | None = None):
    for step, value in curve.items():
        append_csv(
            out / task / f"{method}_s{seed}.csv",
            EvaluationRecord(task, algorithm or method, seed, step, step, [value, value], "abc"),
        )


def test_summary_returns_auc_rank_and_seed_counts(tmp_path):
    out = tmp_path / "study"
    demo = 2837.7575107982793  # bags/hopper's recorded mean return
    steps = [50_000, 100_000, 150_000, 200_000]
    _write(out, "Hopper-v5", "dac", 0, dict(zip(steps, [100, 200, 300, 400])))
    _write(out, "Hopper-v5", "dac", 1, dict(zip(steps, [300, 400, 500, 600])))
    _write(out, "Hopper-v5", "sac", 0, dict(zip(steps, [1000, 1000, 1000, 1000])))
    _write(out, "Hopper-v5", "sac", 1, {50_000: 0.0})  # a partial seed: counted at 50k, not in the AUC
    _write(out, "Hopper-v5", "dac_no_kl_policy", 0, {50_000: 7.0}, algorithm="dac")
    _write(out, "Hopper-v5", "dac_plus", 0, dict(zip(steps, [500, 1000, 1500, 2000])), algorithm="dac_plus")
    _write(out, "Hopper-v5", "rlpd", 0, {50_000: 9000.0}, algorithm="rlpd")  # a modern method not yet at 200k
    text = summary_markdown(out)
    returns = text.split("### Normalised score")[0]
    rows = {
        tuple(c.strip() for c in line.strip("|").split("|")[:2]): line
        for line in returns.splitlines()
        if line.startswith("| Hopper-v5 |")
    }
    dac = rows[("Hopper-v5", "DAC")]
    # 50k: seeds 100 and 300 -> 200 ± 141 (the sample std, ddof = 1: 100 * sqrt(2)); AUC of seed 0 over
    # [50k, 200k] = 250, of seed 1 = 450
    assert "200 ± 141 (2)" in dac and "500 ± 141 (2)" in dac
    assert f"{350 / demo:.2f} ± {100 * 2**0.5 / demo:.2f} (2)" in dac
    sac = rows[("Hopper-v5", "SAC")]
    assert "500 ± 707 (2)" in sac and "1000 ± – (1)" in sac and f"{1000 / demo:.2f} ± – (1)" in sac
    assert "DAC w/o KL policy loss" in text  # the ablation's rows (algorithm dac) under its own name
    rank = next(line for line in text.splitlines() if line.startswith("| Hopper-v5 | 200k |"))
    assert "| 3 of 3 | 1 of 3 | DAC+ (2000) | 3 of 3 | RLPD |" in rank  # RLPD, at 50k only, is not ranked
    assert "DAC is not first at 200k; DAC+ leads with 2000 against DAC's 500" in text
    seeds = text.split("### Seeds per cell")[1]
    assert "| Hopper-v5 | 2 | 1 + 1 (to 50k) | 0 + 1 (to 50k) |" in seeds

    readme = out / "README.md"
    readme.write_text(f"# Study\n\nprose before\n\n{BEGIN}\nold table\n{END}\n\nprose after\n")
    write_summary(out)
    write_summary(out)
    text = readme.read_text()
    assert text.startswith("# Study\n\nprose before\n\n") and text.endswith(f"{END}\n\nprose after\n")
    assert text.count(BEGIN) == 1 and "old table" not in text and "normalised AUC" in text


def test_a_row_in_the_wrong_file_is_named(tmp_path):
    out = tmp_path / "study"
    _write(out, "Hopper-v5", "dac", 0, {10_000: 1.0})
    _write(out, "Hopper-v5", "sac", 1, {10_000: 1.0}, algorithm="dac")
    from dac_ros.experiments.plots import PlotError

    with pytest.raises(PlotError, match="sac_s1.csv"):
        summary_markdown(out)


def test_a_trial_whose_csv_holds_its_whole_curve_is_done_without_its_marker_and_left_as_it_is(tmp_path, capsys):
    """A fresh clone has the committed CSVs but no <state>: a trial whose CSV has every evaluation to its
    steps counts as done (the trainer's rows are not deleted, nothing trains); a gap or a missing last row
    does not, and rows of another seed or method in the file do not count."""
    from dac_ros.experiments import driver
    from dac_ros.experiments.plan import read_marker

    trial, other = plan(["Hopper-v5"], ["sac"], [0, 1], 1500, tmp_path / "out", tmp_path / "state", eval_interval=500)
    path = Path(trial.results)
    for step in (500, 1000):
        append_csv(path, EvaluationRecord("Hopper-v5", "sac", 0, step, step, [1.0], "c0ffee"))
    append_csv(path, EvaluationRecord("Hopper-v5", "dac", 0, 1500, 1500, [1.0], "c0ffee"))  # not this run's
    append_csv(Path(other.results), EvaluationRecord("Hopper-v5", "sac", 1, 1500, 1500, [1.0], "c0ffee"))
    assert read_marker(trial) is None and read_marker(other) is None  # 1500 missing; only 1500
    append_csv(path, EvaluationRecord("Hopper-v5", "sac", 0, 1500, 1500, [2.0], "c0ffee"))
    marker = read_marker(trial)
    assert marker["env_step"] == 1500 and marker["evaluations"] == 3 and "results CSV" in marker["from"]
    assert not trial.marker.exists()
    before = path.read_bytes()
    assert driver.train_group([trial]) == [] and path.read_bytes() == before  # nothing trained or deleted
    assert (
        main(
            [
                "--tasks",
                "Hopper-v5",
                "--methods",
                "sac",
                "--seeds",
                "0-1",
                "--steps",
                "1500",
                "--eval-interval",
                "500",
                "--out",
                str(tmp_path / "out"),
                "--state",
                str(tmp_path / "state"),
                "--dry-run",
            ]
        )
        == 0
    )
    assert capsys.readouterr().out.splitlines()[:2] == ["Hopper-v5/sac_s0  (done)  ", "Hopper-v5/sac_s1  "]
    # a longer study wants more of the curve
    (longer,) = plan(["Hopper-v5"], ["sac"], [0], 2000, tmp_path / "out", tmp_path / "state", eval_interval=500)
    assert read_marker(longer) is None


# ---- a tiny study under local Ray, killed and resumed --------------------------------------------------


def _demos(tmp_path: Path, task: str) -> str:
    """Random-action demonstrations of `task` (their quality does not matter here)."""
    import gymnasium as gym

    from dac_ros.run.demos import save_npz
    from dac_ros.types import Demonstrations

    env = gym.make(task)
    rng = np.random.default_rng(0)
    rows: dict[str, list] = {k: [] for k in ("obs", "actions", "next_obs", "rewards", "dones", "episode_ids")}
    returns = {}
    for ep in range(3):
        obs, _ = env.reset(seed=ep)
        total, done = 0.0, False
        for _ in range(50):
            action = rng.uniform(env.action_space.low, env.action_space.high).astype(np.float32)
            nxt, r, term, trunc, _ = env.step(action)
            for k, v in zip(rows, (obs, action, nxt, r, float(term), ep)):
                rows[k].append(v)
            total, obs, done = total + r, nxt, term or trunc
            if done:
                break
        returns[ep] = total
    arrays = {k: np.asarray(v, dtype=np.int64 if k == "episode_ids" else np.float32) for k, v in rows.items()}
    path = tmp_path / f"{task}.npz"
    save_npz(path, Demonstrations(**arrays, returns=returns))
    return f"{task}={path}"


def _study_cmd(tmp_path: Path, demos: list[str]) -> list[str]:
    return [
        sys.executable,
        "-m",
        "dac_ros.experiments.study",
        "--tasks",
        ",".join(TASKS),
        "--methods",
        ",".join(METHODS),
        "--seeds",
        "0",
        "--steps",
        str(STEPS),
        "--out",
        str(tmp_path / "out"),
        "--state",
        str(tmp_path / "state"),
        "--cpus",
        "1",
        "--max-concurrent",
        "1",
        "--eval-interval",
        "500",
        "--eval-episodes",
        "1",
        "--checkpoint-interval",
        "500",
        "--train-stats-interval",
        "250",
        "--demos",
        *demos,
        "--set",
        "hidden=[32,32]",
        "batch_size=64",
        "warmup_steps=300",
        "dac:rnd_epochs=5",
        "dac:disc_hidden=[32,32]",
        "dac:rnd_hidden=[32,32]",
    ]


def _rows(path: Path) -> list[int]:
    with path.open(newline="") as f:
        return [int(r["env_step"]) for r in csv.DictReader(f)]


def _wait_for(predicate, proc: subprocess.Popen, log: Path, what: str, limit: float = 120.0) -> None:
    """Until `predicate()`; fails (with the driver's log) if the driver exits first or `limit` s pass (a hang
    guard, not a timing assertion)."""
    deadline = time.monotonic() + limit
    while not predicate():
        if proc.poll() is not None or time.monotonic() > deadline:
            pytest.fail(f"waiting for {what}: driver rc={proc.poll()}; log:\n{log.read_text()[-4000:]}")
        time.sleep(0.05)


def _session(sid: int) -> list[int]:
    """The processes of session `sid` (the driver's: its Ray, whose workers have process groups of their own)."""
    pids = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[3]) == sid and fields[0] != "Z":  # fields after the name: state, ppid, pgrp, session
            pids.append(int(stat.parent.name))
    return pids


def _kill_session(proc: subprocess.Popen) -> None:
    """SIGKILL the driver and everything it started (its Ray, workers included), and wait until none is left."""
    while pids := _session(proc.pid):
        for pid in pids:
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        proc.poll()  # reaps the driver
        time.sleep(0.05)
    proc.wait()


@pytest.mark.xdist_group("ray")  # one local Ray at a time (scripts/test.sh runs tests in parallel)
def test_tiny_study_killed_after_its_first_trial_resumes_and_skips_it(tmp_path):
    demos = [_demos(tmp_path, task) for task in TASKS]
    cmd = _study_cmd(tmp_path, demos)
    out, state = tmp_path / "out", tmp_path / "state"
    first = state / TASKS[0] / f"{METHODS[0]}_s0"
    second_ckpt = state / TASKS[0] / f"{METHODS[1]}_s0" / "ckpt" / "state.json"
    env = dict(os.environ, PYTHONPATH=str(ROOT), PYTHONUNBUFFERED="1")
    log = tmp_path / "first.log"
    with log.open("w") as f:
        proc = subprocess.Popen(cmd, stdout=f, stderr=subprocess.STDOUT, env=env, start_new_session=True)
    try:
        # the first trial (seed-major order) finished, the second one checkpointed midway: kill everything
        _wait_for(
            lambda: (first / "done.json").exists() and second_ckpt.exists(),
            proc,
            log,
            "the first trial's done.json and the second's checkpoint",
        )
    finally:
        _kill_session(proc)
    marker = json.loads((first / "done.json").read_text())
    assert marker["starts"] == 1 and marker["env_step"] == STEPS and marker["steps"] == STEPS
    first_csv = out / TASKS[0] / f"{METHODS[0]}_s0.csv"
    first_stat = first_csv.stat()
    assert _rows(first_csv) == [500, 1000, 1500]
    assert not (state / TASKS[0] / f"{METHODS[1]}_s0" / "done.json").exists()

    again = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=300)
    assert again.returncode == 0, again.stdout[-4000:] + again.stderr[-4000:]
    assert f"{N_TRIALS} trials, 1 already done, {N_TRIALS - 1} to run" in again.stdout
    assert f"{N_TRIALS}/{N_TRIALS} trials done" in again.stdout
    # the finished trial was not run again: its marker, start count and CSV are as they were
    assert json.loads((first / "done.json").read_text()) == marker
    assert first_csv.stat().st_mtime_ns == first_stat.st_mtime_ns
    second = json.loads((state / TASKS[0] / f"{METHODS[1]}_s0" / "done.json").read_text())
    assert second["starts"] == 2 and second["resumed_from_step"] >= 500  # continued from its checkpoint
    # every start is recorded with the step it started from and the machine (whose kernels round the floats)
    history = json.loads((state / TASKS[0] / f"{METHODS[1]}_s0" / "starts.json").read_text())["history"]
    assert [h["start"] for h in history] == [1, 2]
    assert history[0]["from_step"] == 0 and history[1]["from_step"] == second["resumed_from_step"]
    assert second["machine"]["cpu"] == history[1]["cpu"] != "" and isinstance(second["machine"]["isa"], list)
    for task in TASKS:
        for method in METHODS:
            path = out / task / f"{method}_s0.csv"
            assert _rows(path) == [500, 1000, 1500], path  # every evaluation once, none lost or repeated
            with path.open(newline="") as f:
                assert {r["algorithm"] for r in csv.DictReader(f)} == {method}
            # the learner's statistics, each window once (updates from the 300th step on), through the kill too
            stats = read_train_stats(out / task / "train" / f"{method}_s0.csv")
            assert stats["loss/q"][0].tolist() == [500, 750, 1000, 1250, 1500], (task, method)
    # a third start finds nothing to do, also without the state directory (a fresh clone has only the CSVs)
    stamps = {p: p.stat().st_mtime_ns for p in out.rglob("*.csv")}
    fresh = [tmp_path / "fresh_state" if arg == str(state) else arg for arg in cmd]
    third = subprocess.run(fresh, capture_output=True, text=True, env=env, timeout=120)
    assert third.returncode == 0 and f"{N_TRIALS} already done, 0 to run" in third.stdout, third.stdout + third.stderr
    assert {p: p.stat().st_mtime_ns for p in out.rglob("*.csv")} == stamps

    assert main(["summary", "--out", str(out), "--steps", str(STEPS)]) == 0
    text = (out / "README.md").read_text()
    for task in TASKS:
        assert f"| {task} | DAC |" in text and f"| {task} | SAC |" in text
        assert f"| {task} | 1 | 1 |" in text  # one complete seed per cell
    assert main(["plot", "--out", str(out)]) == 0
    assert (out / "fig1.png").stat().st_size > 10_000 and not (out / "fig2.png").exists()
    assert (out / "diagnostics.png").stat().st_size > 10_000
    curves = train_stats_curves(out)
    steps, mean, _, n = curves[(TASKS[0], "dac", "support/replay")]
    assert steps.tolist() == [500, 750, 1000, 1250, 1500] and n == 1 and ((0 <= mean) & (mean <= 1)).all()
    assert (TASKS[0], "sac", "entropy") in curves and (TASKS[0], "sac", "support/replay") not in curves


# ---- seeds of one (task, method) in one trial (--ensemble) ------------------------------------------------

TINY_SETS = ["hidden=[32,32]", "batch_size=64", "warmup_steps=300"]


def test_a_group_skips_its_done_seed_and_brings_the_others_to_one_step_first(tmp_path, monkeypatch, one_torch_thread):
    """Seed 0 done, seed 1 checkpointed at step 600, seed 2 not started: seed 2 alone to 600, then 1 and 2 as
    one ensemble to the end; seed 0's files are not touched. Without Ray (`train_group` is the trial's body)."""
    import dac_ros.run.ensemble
    from dac_ros.experiments import driver
    from dac_ros.run.trainer import InProcessTrainer

    steps = 1000
    trials = plan(
        ["InvertedPendulum-v5"],
        ["sac"],
        [0, 1, 2],
        steps,
        tmp_path / "out",
        tmp_path / "state",
        sets=TINY_SETS,
        eval_interval=500,
        eval_episodes=1,
        checkpoint_interval=500,
    )
    t0, t1, t2 = trials
    t0.trial_dir.mkdir(parents=True)
    t0.marker.write_text(json.dumps({"steps": steps, "by": "hand"}))
    before = t0.marker.read_text()
    alone = InProcessTrainer(driver._run_config(t1))
    alone.train(600)  # checkpoints at step 600 (its evaluation at 500 in its CSV)
    alone.close()
    assert driver.checkpoint_step(t1) == 600 and driver.checkpoint_step(t2) == 0

    ensembles = []

    class Spy(dac_ros.run.ensemble.EnsembleTrainer):
        def __init__(self, run, seeds, **kw):
            ensembles.append(list(seeds))
            super().__init__(run, seeds, **kw)

    monkeypatch.setattr(dac_ros.run.ensemble, "EnsembleTrainer", Spy)
    reports = []
    assert [t.seed for t in driver.train_group(trials, reports.append)] == [1, 2]
    assert ensembles == [[1, 2]]  # seed 2 caught up alone (the single-seed trainer), then one ensemble
    assert [r["env_step"] for r in reports] == [500, 1000]
    assert "return_s1" not in reports[0] and {"return_s1", "return_s2"} <= set(reports[1])
    assert reports[1]["mean_return"] == pytest.approx((reports[1]["return_s1"] + reports[1]["return_s2"]) / 2)
    assert t0.marker.read_text() == before and not Path(t0.results).exists()  # the done seed: untouched
    assert not (t0.trial_dir / "starts.json").exists()
    for t, resumed in ((t1, 600), (t2, 0)):
        marker = json.loads(t.marker.read_text())
        assert (marker["seed"], marker["env_step"], marker["ensemble"]) == (t.seed, steps, [1, 2])
        assert marker["resumed_from_step"] == resumed and marker["starts"] == 1
        assert _rows(Path(t.results)) == [500, 1000]  # each evaluation once
        assert not Path(t.checkpoint_dir).exists()
    assert driver.train_group(trials, reports.append) == [] and len(reports) == 2  # all done: nothing runs


def test_a_seed_trained_again_from_step_0_keeps_its_old_rows_until_the_new_run_passes_them(tmp_path, one_torch_thread):
    """A seed with rows in <out> to step 1000 (from a machine whose <state> is lost) and no checkpoint trains
    from step 0: its old evaluation and learner-statistics rows stay in <out> while the new run is behind them,
    the new rows replace them once they reach step 1000, and rows a start killed before its first checkpoint
    left staged are not carried over. Without Ray (`train_group` is the trial's body)."""
    from dac_ros.experiments import driver
    from dac_ros.run.train_stats import STATS_FIELDS

    (trial,) = plan(
        ["InvertedPendulum-v5"],
        ["sac"],
        [0],
        1500,
        tmp_path / "out",
        tmp_path / "state",
        sets=TINY_SETS,
        eval_interval=500,
        eval_episodes=1,
        checkpoint_interval=500,
        train_stats_interval=250,
    )
    results, stats = Path(trial.results), Path(trial.train_stats)
    for step in (500, 1000):
        append_csv(results, EvaluationRecord("InvertedPendulum-v5", "sac", 0, step, step, [-7.0], "01d"))
    stats.parent.mkdir(parents=True)
    with stats.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=STATS_FIELDS)
        w.writeheader()
        w.writerows(
            {
                "task": "InvertedPendulum-v5",
                "algorithm": "sac",
                "seed": 0,
                "env_step": step,
                "update_step": step,
                "updates": 250,
                "stat": "loss/q",
                "mean": "1",
                "commit": "01d",
            }
            for step in (500, 750, 1000)
        )
    staged_results, staged_stats = trial.staged
    staged_results.parent.mkdir(parents=True)
    append_csv(staged_results, EvaluationRecord("InvertedPendulum-v5", "sac", 0, 9000, 9000, [5.0], "dead"))
    seen = {}

    def report(metrics):  # after each evaluation step, once its rows are published (or not)
        seen[metrics["env_step"]] = (
            [(r["env_step"], r["commit"]) for r in _csv(results)],
            {r["commit"] for r in _csv(stats)},
        )

    assert [t.seed for t in driver.train_group([trial], report)] == [0]
    assert sorted(seen) == [500, 1000, 1500]
    assert seen[500] == ([("500", "01d"), ("1000", "01d")], {"01d"})  # the new run is behind: old rows stay
    new_commit = {c for _, c in seen[1000][0]}
    assert len(new_commit) == 1 and new_commit != {"01d"} and [s for s, _ in seen[1000][0]] == ["500", "1000"]
    assert "01d" not in seen[1000][1]  # its statistics reached step 1000 too (windows 250 ... 1000)
    assert _rows(results) == [500, 1000, 1500]  # the dead start's staged row 9000 was not carried over
    assert [float(r["returns"].strip("[]")) != -7.0 for r in _csv(results)] == [True] * 3
    assert read_train_stats(stats)["loss/q"][0].tolist() == [500, 750, 1000, 1250, 1500]
    marker = json.loads(trial.marker.read_text())
    assert marker["env_step"] == 1500 and marker["resumed_from_step"] == 0
    assert {marker["commit"]} == {r["commit"] for r in _csv(results)} == new_commit  # the rows' own commit
    assert not staged_results.parent.exists() and not Path(trial.checkpoint_dir).exists()


def _csv(path: Path) -> list[dict]:
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


@pytest.mark.xdist_group("ray")  # one local Ray at a time (scripts/test.sh runs tests in parallel)
def test_ensemble_study_killed_midway_resumes_and_writes_what_dac_train_seeds_writes(tmp_path, one_torch_thread):
    """--ensemble 2: SAC seeds 0 and 1 of one task as one trial, killed once both seeds have checkpointed,
    started again; then each seed's CSV is the one `dac-train --seeds 0-1` writes (the same rows, commit
    included)."""
    from dac_ros.run.cli import main as train_main

    task, out, state = "InvertedPendulum-v5", tmp_path / "out", tmp_path / "state"
    common = ["--eval-interval", "500", "--eval-episodes", "1", "--checkpoint-interval", "500"]
    cmd = [
        sys.executable,
        "-m",
        "dac_ros.experiments.study",
        "--tasks",
        task,
        "--methods",
        "sac",
        "--seeds",
        "0-1",
        "--steps",
        str(STEPS),
        "--out",
        str(out),
        "--state",
        str(state),
        "--cpus",
        "1",
        "--ensemble",
        "2",
        *common,
        "--set",
        *TINY_SETS,
    ]
    env = dict(os.environ, PYTHONPATH=str(ROOT), PYTHONUNBUFFERED="1")
    dirs = [state / task / f"sac_s{s}" for s in (0, 1)]

    def both_checkpointed() -> bool:  # at one step, before the end
        try:
            at = {json.loads((d / "ckpt" / "state.json").read_text())["counters"][0] for d in dirs}
        except (OSError, ValueError, KeyError):
            return False
        return len(at) == 1 and 0 < at.pop() < STEPS

    log = tmp_path / "first.log"
    with log.open("w") as f:
        proc = subprocess.Popen(cmd, stdout=f, stderr=subprocess.STDOUT, env=env, start_new_session=True)
    try:
        _wait_for(both_checkpointed, proc, log, "both seeds' checkpoints at one step")
    finally:
        _kill_session(proc)
    assert "started InvertedPendulum-v5/sac_s0-1" in log.read_text()
    assert not any((d / "done.json").exists() for d in dirs)

    again = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=300)
    assert again.returncode == 0, again.stdout[-4000:] + again.stderr[-4000:]
    assert "1 trials of 2 seeds, 0 already done, 1 to run (2 seeds)" in again.stdout
    assert "finished InvertedPendulum-v5/sac_s0-1" in again.stdout and "2/2 seeds done" in again.stdout
    for seed, d in enumerate(dirs):
        marker = json.loads((d / "done.json").read_text())
        assert (marker["seed"], marker["env_step"], marker["ensemble"], marker["starts"]) == (seed, STEPS, [0, 1], 2)
        assert marker["resumed_from_step"] >= 500  # continued from its checkpoint
        assert _rows(out / task / f"sac_s{seed}.csv") == [500, 1000, 1500]  # every evaluation once
    third = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=120)
    assert third.returncode == 0 and "1 already done, 0 to run" in third.stdout

    ref = tmp_path / "dac_train"
    assert (
        train_main(
            [
                "--task",
                task,
                "--algorithm",
                "sac",
                "--seeds",
                "0-1",
                "--steps",
                str(STEPS),
                *common,
                "--results",
                str(ref / "sac_s{seed}.csv"),
                "--output",
                str(ref / "run"),
                "--threads",
                "1",
                "--set",
                *TINY_SETS,
            ]
        )
        == 0
    )
    for seed in (0, 1):
        assert _csv(out / task / f"sac_s{seed}.csv") == _csv(ref / f"sac_s{seed}.csv"), seed


def test_plot_draws_fig1_without_the_ablations_and_variants_fig2_and_variants_png_with_them(tmp_path, monkeypatch):
    import dac_ros.experiments.plots
    from dac_ros.experiments.report import plot_study

    out = tmp_path / "study"
    for task, method in (
        ("Hopper-v5", "dac"),
        ("Hopper-v5", "gail"),
        ("HalfCheetah-v5", "dac"),
        ("HalfCheetah-v5", "dac_no_kl_reward"),
        ("HalfCheetah-v5", "dac_no_kl_policy"),
        ("Hopper-v5", "dac_exact_log_pi"),
        ("HalfCheetah-v5", "ddpgfd"),
        ("HalfCheetah-v5", "ddpgfd_n1"),
    ):
        for seed in (0, 1):
            _write(
                out, task, method, seed, {10_000: 10.0 + seed, 20_000: 20.0 + seed}, algorithm=STUDY_METHODS[method][0]
            )
    calls = {}
    real = dac_ros.experiments.plots.plot_learning_curves

    def spy(paths, path, **kw):
        calls[Path(path).name] = ({(c.task, c.algorithm) for c in kw["curves"]}, kw["demo_values"])
        return real(paths, path, **kw)

    monkeypatch.setattr(dac_ros.experiments.plots, "plot_learning_curves", spy)
    assert [p.name for p in plot_study(out)] == ["fig1.png", "fig2.png", "variants.png"]
    assert calls["fig1.png"][0] == {
        ("Hopper-v5", "dac"),
        ("Hopper-v5", "gail"),
        ("HalfCheetah-v5", "dac"),
        ("HalfCheetah-v5", "ddpgfd"),
    }
    assert calls["variants.png"][0] == {
        ("Hopper-v5", "dac"),
        ("Hopper-v5", "dac_exact_log_pi"),
        ("HalfCheetah-v5", "ddpgfd"),
        ("HalfCheetah-v5", "ddpgfd_n1"),
    }
    assert calls["fig2.png"][0] == {("HalfCheetah-v5", m) for m in ("dac", "dac_no_kl_reward", "dac_no_kl_policy")}
    demo = calls["fig1.png"][1]
    assert demo["Hopper-v5"][0] == pytest.approx(2837.7575107982793)  # bags/hopper's recorded mean
    assert demo["HalfCheetah-v5"][0] == pytest.approx(4225.51709853788)
    assert all((out / name).stat().st_size > 10_000 for name in calls)


def test_diagnostics_average_the_seeds_that_reach_the_last_step_and_a_bad_stats_file_is_named(tmp_path, capsys):
    from dac_ros.run.train_stats import TrainStats

    out = tmp_path / "study"
    _write(out, "Hopper-v5", "dac", 0, {10_000: 10.0}, algorithm="dac")
    for seed, (steps, base) in enumerate((((10_000, 15_000), 0.5), ((10_000, 15_000, 20_000), 0.7))):
        ts = TrainStats(out / "Hopper-v5" / "train" / f"dac_s{seed}.csv", "Hopper-v5", "dac", seed, interval=5000)
        for step in steps:
            ts.add({"support/replay": base + step / 1e6}, step, step)
    steps, mean, std, n = train_stats_curves(out)[("Hopper-v5", "dac", "support/replay")]
    # only seed 1 reaches the last step (20k): seed 0, behind, is left out rather than cutting the curve at 15k
    assert steps.tolist() == [10_000, 15_000, 20_000] and n == 1
    assert mean.tolist() == pytest.approx([0.71, 0.715, 0.72]) and np.isnan(std).all()  # no sample std of one
    ts = TrainStats(out / "Hopper-v5" / "train" / "dac_s0.csv", "Hopper-v5", "dac", 0, interval=5000)
    ts.add({"support/replay": 0.5 + 20_000 / 1e6}, 20_000, 20_000)  # seed 0 catches up
    steps, mean, std, n = train_stats_curves(out)[("Hopper-v5", "dac", "support/replay")]
    assert steps.tolist() == [10_000, 15_000, 20_000] and n == 2
    assert mean.tolist() == pytest.approx([0.61, 0.615, 0.62])
    assert std.tolist() == pytest.approx([0.2 / 2**0.5] * 3)  # sample std (ddof = 1) of 0.5x and 0.7x
    assert main(["plot", "--out", str(out)]) == 0 and (out / "diagnostics.png").stat().st_size > 10_000
    text = summary_markdown(out, budget=20_000, at=(10_000, 20_000))
    assert "| Hopper-v5 | DAC | support on replay states | 0.61 (2) | 0.62 (2) |" in text
    (out / "Hopper-v5" / "train" / "dac_s1.csv").write_text("env_step,stat,mean\n5000,kl_reward,x\n")
    assert main(["plot", "--out", str(out)]) == 2
    assert "dac_s1.csv:2: bad row" in capsys.readouterr().err
