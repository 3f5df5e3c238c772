"""The study of the paper's Fig. 1 and Fig. 2: every method on the five delayed tasks (N = 10), 200k
environment steps, five seeds, on Ray Tune; then the figures and the summary tables from the CSVs.

    dac-study --tasks Hopper-v5,HalfCheetah-v5 --methods dac,sac,gail --seeds 0-4 --steps 200000 \
        [--out benchmarks/results/study] [--state runs/study] [--address ray://HOST:10001] \
        [--cpus-per-trial 1] [--gpus-per-trial auto] [--max-concurrent N] [--order seed-major|cheap-first] \
        [--ensemble 1] [--set FIELD=VALUE | METHOD:FIELD=VALUE ...] [--eval-interval 10000 --eval-episodes 10]
    dac-study plot    [--out benchmarks/results/study]     # fig1.png, fig2.png, variants.png, diagnostics.png
    dac-study summary [--out benchmarks/results/study]     # the tables of README.md, between its markers

One Ray Tune trial per (task, method, seed) by default, each the in-process trainer (dac_ros.trainer) with its
checkpoint in <state>/<task>/<method>_s<seed>/ckpt/ every 10k steps and its evaluation rows (Section 5.1)
in <out>/<task>/<method>_s<seed>.csv, the learner's statistics (dac_ros/train_stats.py: losses, DAC's support
estimate on the replay states and KL reward, the policy's log std, ...) in <out>/<task>/train/, same name. A
finished trial leaves done.json beside ckpt/ (which it removes unless --keep-checkpoints) and a later study
skips it; a killed study started again with the same command resumes every unfinished trial from its
checkpoint (the trainer drops the rows written after it). The trainer writes a trial's rows to
<state>/<task>/<method>_s<seed>/rows/, and the study copies them to <out> after each evaluation once they
reach as far as the rows there (`publish_rows`): a seed trained again from step 0 keeps its earlier curve
in <out> until the new run passes it. By default Ray
runs embedded in this process (nothing to start by hand); --address joins a running cluster, whose machines
need this checkout importable (PYTHONPATH is handed to the workers when set). Methods: the six of Fig. 1
and the two Fig. 2 ablations of DAC, dac_no_kl_reward (use_kl_reward=false) and dac_no_kl_policy
(use_kl_policy_loss=false), which run only on --ablation-tasks (HalfCheetah-v5, as in Fig. 2).

--ensemble N: one trial trains up to N seeds of a (task, method) as one vectorised model (dac_ros/ensemble.py;
sac, dac and the two ablations; the other methods stay one seed a trial), with --cpus-per-trial CPUs whatever
its seeds. The groups are consecutive seeds of the plan (`group_trials`; with cheap-first none spans the
third seed of its cell, so every cell still gets three seeds before any gets a fourth: --ensemble 5, seeds
0-4, trains 0-2 then 3-4) and are named for their seeds (Hopper-v5/dac_s0-2). Every seed keeps the files of
a trial of its own: its CSV, its single-seed checkpoint in <state>/<task>/<method>_s<seed>/ckpt/ and its
done.json, so a study with another --ensemble (1 included) and the summary see the same files. The group
is the unit of scheduling, the seed the unit of work: a restarted study forms the same groups, skips the
seeds with done.json and trains the rest of each group together from their checkpoints (seeds whose
checkpoints stand at different steps first catch up to one step: `train_group`).
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import math
import os
import re
import shutil
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from dac_ros.config import TASKS

ROOT = Path(__file__).resolve().parent.parent
DEFAULT_OUT = "benchmarks/results/study"
DEFAULT_STATE = "runs/study"

# method name -> (algorithm, algo overrides); the ablations are DAC with one KL term removed (Fig. 2)
METHODS: dict[str, tuple[str, dict[str, Any]]] = {
    "dac": ("dac", {}), "sac": ("sac", {}), "gail": ("gail", {}), "pofd": ("pofd", {}),
    "pofd_bc": ("pofd_bc", {}), "ddpgfd": ("ddpgfd", {}),
    "dac_no_kl_reward": ("dac", {"use_kl_reward": False}),
    "dac_no_kl_policy": ("dac", {"use_kl_policy_loss": False}),
    "dac_policy_reg": ("dac", {"policy_reg": 1e-3}),
    "dac_exact_log_pi": ("dac", {"exact_log_pi": True}),
    "dac_exact_log_pi_mu_x10": ("dac", {"exact_log_pi": True, "mu_factor": 10.0}),
    "ddpgfd_n1": ("ddpgfd", {"n_step": 1}),
    # the screening of DAC's switches (docs/algorithm.md, "DAC+: the switches"): one switch at a time on top of
    # dac_exact_log_pi, the variant measured to hold the policy's std
    "dac_elp_n10": ("dac", {"exact_log_pi": True, "n_step": 10}),
    "dac_elp_demo50": ("dac", {"exact_log_pi": True, "demo_batch_fraction": 0.5}),
    "dac_elp_ln": ("dac", {"exact_log_pi": True, "critic_layer_norm": True}),
    "dac_elp_gp10": ("dac", {"exact_log_pi": True, "disc_grad_penalty": 10.0}),
    "dac_elp_warm1k": ("dac", {"exact_log_pi": True, "warmup_steps": 1000}),
    "rlpd": ("rlpd", {}), "rlpd_utd5": ("rlpd", {"updates_per_step": 5}),
}
SCREENING = ("dac_elp_n10", "dac_elp_demo50", "dac_elp_ln", "dac_elp_gp10", "dac_elp_warm1k")
"""DAC's switches screened one at a time, each on top of dac_exact_log_pi (issue: Hopper-v5, Walker2d-v5 and
Humanoid-v5 at 100k, 3 seeds): n_step=10 (Eq. 10 with a 10-step return across the N = 10 delay),
demo_batch_fraction=0.5 (D_E with its delayed rewards in half of each critic batch), critic_layer_norm,
disc_grad_penalty=10 and warmup_steps=1000. Labelled variants (VARIANTS)."""
FIG1_METHODS = ("dac", "sac", "gail", "pofd", "pofd_bc", "ddpgfd")
MODERN = ("rlpd", "rlpd_utd5")
"""RLPD (docs/baselines.md "RLPD"), the modern anchor beside the paper's six: in fig1.png and ranked with them in the
summary; run only when named (not in `--methods all`). rlpd_utd5 is RLPD at update-to-data ratio 5, labelled, for
machines where the published ratio of 20 is beyond the study's compute."""
ABLATIONS = ("dac_no_kl_reward", "dac_no_kl_policy")
VARIANTS = ("dac_policy_reg", "dac_exact_log_pi", "dac_exact_log_pi_mu_x10", "ddpgfd_n1", *SCREENING)
"""Labelled variants, never the default and not in `--methods all` (named to run). Of DAC, against the collapse
of the policy's std that Eq. 13 alone lets happen (docs/algorithm.md "Policy std"): dac_policy_reg adds the SAC
code's Gaussian-parameter regulariser (policy_reg=1e-3); dac_exact_log_pi differentiates the KL term's log pi
part exactly (exact_log_pi=true); dac_exact_log_pi_mu_x10 adds, against the support estimate that scores nearly
every state as demonstrated (docs/algorithm.md "Support estimator inputs"), 10x Table 1's mu in Eq. 15. Of
DDPGfD, ddpgfd_n1 (n_step=1: both TD losses 1-step) tests whether its lead comes from a 10-step return that spans the
reward delay N = 10 (docs/baselines.md). Drawn in variants.png beside the method each changes
(not in fig1.png), listed in the tables, not ranked."""
# cost per environment step, cheapest first: on-policy (one update per 1000 steps), then the off-policy ones
COST_TIER = {"gail": 0, "pofd": 0, "pofd_bc": 0, "sac": 1, "ddpgfd": 1, "dac": 2, "dac_no_kl_reward": 2,
             "dac_no_kl_policy": 2, "dac_policy_reg": 2, "dac_exact_log_pi": 2,
             "dac_exact_log_pi_mu_x10": 2, "ddpgfd_n1": 1, **dict.fromkeys(SCREENING, 2), **dict.fromkeys(MODERN, 3)}
DEMO_BAGS = {name: spec.bag for name, spec in TASKS.items()}  # config.TaskSpec.bag
PAPER_TASKS = tuple(TASKS)
SUMMARY_STEPS = (50_000, 100_000, 200_000)
# the first seeds every cell gets before any cell gets another one (issue: "3 seeds in every cell first")
FIRST_ROUND_SEEDS = 3
BEGIN = "<!-- BEGIN dac-study summary: generated by `dac-study summary`, edits between the markers are lost -->"
END = "<!-- END dac-study summary -->"


class StudyError(ValueError):
    """A study request that cannot run (unknown task or method, bad seed range, bad override)."""


# ---- the plan: which trials, in which order ------------------------------------------------------------

@dataclass(frozen=True)
class Trial:
    """One run of the study; everything the Ray worker needs, as plain values."""

    task: str
    method: str
    algorithm: str
    seed: int
    steps: int
    demos: str
    results: str
    checkpoint_dir: str
    algo: dict[str, Any] = field(default_factory=dict)
    reward_delay: int = 10
    eval_interval: int = 10_000
    eval_episodes: int = 10
    checkpoint_interval: int = 10_000
    train_stats_interval: int = 5_000
    threads: int = 1
    keep_checkpoint: bool = False
    """Keep ckpt/ of a finished trial (default: removed once done.json is written; it holds the replay)."""

    @property
    def name(self) -> str:
        return f"{self.task}/{self.method}_s{self.seed}"

    @property
    def train_stats(self) -> str:
        """<out>/<task>/train/<method>_s<seed>.csv: the learner's statistics over the run (dac_ros/train_stats.py)."""
        return str(Path(self.results).parent / "train" / Path(self.results).name)

    @property
    def trial_dir(self) -> Path:
        """<state>/<task>/<method>_s<seed>: the checkpoint (ckpt/, replaced whole at every save, so nothing
        else may live in it), rows/ (`staged`), done.json and starts.json."""
        return Path(self.checkpoint_dir).parent

    @property
    def marker(self) -> Path:
        return self.trial_dir / "done.json"

    @property
    def staged(self) -> tuple[Path, Path]:
        """<trial_dir>/rows/results.csv and rows/train_stats.csv: where the trainer writes the trial's rows.
        `publish_rows` copies them over `results` and `train_stats` once they reach as far as the rows there,
        so a seed trained again from step 0 leaves its earlier curve in <out> until the new one passes it."""
        return self.rows_dir / "results.csv", self.rows_dir / "train_stats.csv"

    @property
    def rows_dir(self) -> Path:
        return self.trial_dir / "rows"

    @property
    def published(self) -> tuple[Path, Path]:
        return Path(self.results), Path(self.train_stats)


def parse_seeds(text: str) -> list[int]:
    """'0-4' -> [0, 1, 2, 3, 4]; '0,2,5-6' -> [0, 2, 5, 6]."""
    seeds: list[int] = []
    for part in text.split(","):
        part = part.strip()
        m = re.fullmatch(r"(\d+)(?:-(\d+))?", part)
        if not m:
            raise StudyError(f"--seeds {text!r}: expected e.g. 0-4 or 0,2,3 (bad part {part!r})")
        lo, hi = int(m.group(1)), int(m.group(2) or m.group(1))
        if hi < lo:
            raise StudyError(f"--seeds {text!r}: empty range {part!r}")
        seeds += [s for s in range(lo, hi + 1) if s not in seeds]
    return seeds


def _names(text: str, known: tuple[str, ...] | list[str], what: str) -> list[str]:
    items = [t.strip() for t in text.split(",") if t.strip()]
    if items == ["all"]:
        return list(known)
    if not items:
        raise StudyError(f"--{what}: empty list")
    return items


def parse_sets(items: list[str], methods: list[str]) -> tuple[dict[str, str], dict[str, dict[str, str]]]:
    """--set FIELD=VALUE (every method whose config has FIELD) and METHOD:FIELD=VALUE (that method only)."""
    common: dict[str, str] = {}
    per_method: dict[str, dict[str, str]] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise StudyError(f"--set {item!r}: expected FIELD=VALUE or METHOD:FIELD=VALUE")
        method, colon, name = key.strip().rpartition(":")
        if colon:
            if method not in methods:
                raise StudyError(f"--set {item!r}: {method!r} is not one of the study's methods ({', '.join(methods)})")
            per_method.setdefault(method, {})[name] = value.strip()
        else:
            common[name] = value.strip()
    return common, per_method


def _overrides(method: str, task: str, common: dict[str, str], per_method: dict[str, dict[str, str]]) -> dict:
    import dataclasses

    from dac_ros.config import config_for

    try:
        from dac_ros.config import parse_overrides
    except ImportError:  # its home before the config refactor (the study may run from an older snapshot)
        from dac_ros.params import parse_overrides

    algorithm, fixed = METHODS[method]
    fields = {f.name for f in dataclasses.fields(config_for(algorithm, task))}
    wanted = {k: v for k, v in common.items() if k in fields}
    wanted.update(per_method.get(method, {}))
    try:
        out = parse_overrides(algorithm, task, wanted)
    except ValueError as e:
        raise StudyError(f"--set for {method} on {task}: {e}") from None
    clash = sorted(set(out) & set(fixed))
    if clash:
        raise StudyError(f"--set {', '.join(clash)} for {method}: the method fixes {fixed}")
    return {**out, **fixed}


def plan(tasks: list[str], methods: list[str], seeds: list[int], steps: int, out: Path, state: Path, *,
         ablation_tasks: list[str] | None = None, order: str = "seed-major", sets: list[str] | None = None,
         demos: dict[str, str] | None = None, **run_fields: Any) -> list[Trial]:
    """The trials of the study, in the order they are started.

    seed-major: seed by seed (each seed on every task and method before the next seed). cheap-first: the
    first FIRST_ROUND_SEEDS seeds of every cell before another seed of any; within that round the on-policy
    methods (all their seeds) first, then the off-policy ones seed by seed (SAC and DDPGfD before DAC in
    each); then the further seeds one round at a time, likewise."""
    from dac_ros.config import task_spec

    if steps <= 0:
        raise StudyError(f"--steps must be positive, got {steps}")
    for task in tasks:
        try:
            task_spec(task)
        except ValueError as e:
            raise StudyError(f"--tasks: {e}") from None
    unknown = [m for m in methods if m not in METHODS]
    if unknown:
        raise StudyError(f"--methods: unknown {', '.join(unknown)}; known: {', '.join(METHODS)}")
    if order not in ("seed-major", "cheap-first"):
        raise StudyError(f"--order {order!r}: expected seed-major or cheap-first")
    ablation_tasks = ["HalfCheetah-v5"] if ablation_tasks is None else ablation_tasks
    common, per_method = parse_sets(sets or [], methods)
    demos = {**DEMO_BAGS, **(demos or {})}
    from dac_ros.algos import ALGORITHMS

    used: set[str] = set()
    trials = []
    for si, seed in enumerate(seeds):
        for ti, task in enumerate(tasks):
            for mi, method in enumerate(methods):
                if method in ABLATIONS and "all" not in ablation_tasks and task not in ablation_tasks:
                    continue
                algorithm = METHODS[method][0]
                algo = _overrides(method, task, common, per_method)
                used |= set(algo)
                demo = ""
                if ALGORITHMS[algorithm].uses_demonstrations:
                    if task not in demos:
                        raise StudyError(f"{method} on {task} needs demonstrations: give --demos {task}=PATH")
                    demo = str((ROOT / demos[task]).resolve()) if not Path(demos[task]).is_absolute() else demos[task]
                trial = Trial(task, method, algorithm, seed, steps, demo,
                              str((out / task / f"{method}_s{seed}.csv").resolve()),
                              str((state / task / f"{method}_s{seed}" / "ckpt").resolve()), algo, **run_fields)
                rnd = max(0, si - FIRST_ROUND_SEEDS + 1)
                tier = COST_TIER[method]
                key = (si, ti, mi) if order == "seed-major" else (rnd, tier > 0, si, tier, ti, mi)
                trials.append((key, trial))
    unused = sorted(set(common) - used)
    if unused:
        raise StudyError(f"--set {', '.join(unused)}: no method of the study has such a field")
    if not trials:
        raise StudyError("the study has no trials (ablations run only on --ablation-tasks)")
    return [t for _, t in sorted(trials, key=lambda kt: kt[0])]


def seed_label(seeds: list[int] | tuple[int, ...]) -> str:
    """[0, 1, 2] -> '0-2'; [0, 2, 5, 6] -> '0,2,5-6' (runs of consecutive seeds as ranges)."""
    parts: list[str] = []
    i = 0
    while i < len(seeds):
        j = i
        while j + 1 < len(seeds) and seeds[j + 1] == seeds[j] + 1:
            j += 1
        parts.append(str(seeds[i]) if j == i else f"{seeds[i]}-{seeds[j]}")
        i = j + 1
    return ",".join(parts)


@dataclass(frozen=True)
class Group:
    """The seeds of one (task, method) that one Ray Tune trial trains, as one ensemble (dac_ros/ensemble.py)
    when it holds several; every seed keeps the files of a trial of its own (Trial: CSV, ckpt/, done.json)."""

    trials: tuple[Trial, ...]

    @property
    def task(self) -> str:
        return self.trials[0].task

    @property
    def method(self) -> str:
        return self.trials[0].method

    @property
    def seeds(self) -> list[int]:
        return [t.seed for t in self.trials]

    @property
    def name(self) -> str:
        """Hopper-v5/dac_s0-2 (a group of one seed: the trial's own name, Hopper-v5/dac_s0)."""
        return f"{self.task}/{self.method}_s{seed_label(self.seeds)}"


def supports_ensemble(method: str) -> bool:
    """Whether the method's algorithm trains several seeds in one model (SAC, DAC and the DAC ablations)."""
    from dac_ros.algos import ALGORITHMS

    return bool(getattr(ALGORITHMS[METHODS[method][0]], "supports_ensemble", False))


def group_trials(trials: list[Trial], ensemble: int = 1, order: str = "seed-major") -> list[Group]:
    """The Ray Tune trials of a plan (`plan`'s order): the seeds of each (task, method) whose algorithm
    supports an ensemble in groups of up to `ensemble` consecutive seeds of the plan, every other method
    one seed a group. A group starts where its first seed stands in the plan. With cheap-first no group
    holds seeds from both sides of the FIRST_ROUND_SEEDS-th seed of its cell, so every cell still gets its
    first FIRST_ROUND_SEEDS seeds before any cell gets another (e.g. --ensemble 5, seeds 0-4: 0-2, then 3-4).
    The groups depend only on the plan, never on which seeds are done, so a restarted study forms the same
    ones (a group's finished seeds are skipped when it runs: `train_group`)."""
    if ensemble < 1:
        raise StudyError(f"--ensemble {ensemble}: expected at least 1 (seeds per trial)")
    cells: dict[tuple[str, str], list[list[int]]] = {}  # (task, method) -> groups, as indices into `trials`
    for i, t in enumerate(trials):
        chunks = cells.setdefault((t.task, t.method), [])
        size = ensemble if supports_ensemble(t.method) else 1
        index = sum(len(c) for c in chunks)  # the seed's place in its cell (plans list a cell's seeds in order)
        boundary = order == "cheap-first" and index == FIRST_ROUND_SEEDS
        if not chunks or len(chunks[-1]) >= size or boundary:
            chunks.append([])
        chunks[-1].append(i)
    groups = sorted((c for chunks in cells.values() for c in chunks), key=lambda c: c[0])
    return [Group(tuple(trials[i] for i in c)) for c in groups]


def read_marker(trial: Trial) -> dict | None:
    """The done.json of a trial finished with at least its steps; else, where the results CSV already holds
    the trial's whole curve, a marker saying so (`curve_marker`); else None."""
    try:
        marker = json.loads(trial.marker.read_text())
    except (OSError, ValueError):
        marker = None
    if isinstance(marker, dict) and int(marker.get("steps", 0)) >= trial.steps:
        return marker
    return curve_marker(trial)


def curve_steps(trial: Trial) -> list[int]:
    """The environment steps of the trial's rows in its results CSV (none for a missing or unreadable file)."""
    from dac_ros.evaluation import read_csv

    try:
        rows = read_csv(trial.results)
    except (OSError, KeyError, ValueError):
        return []
    run = (trial.task, trial.algorithm, trial.seed)
    return sorted(r.env_step for r in rows if (r.task, r.algorithm, r.seed) == run)


def curve_marker(trial: Trial) -> dict | None:
    """A trial is done, without its done.json, when its results CSV holds every evaluation of the run to its
    steps (`evaluation_due`, the trainer's own rule): a fresh clone carries the committed CSVs but not
    <state>, and a study started there must neither train those trials again nor delete their rows."""
    from dac_ros.simloop import evaluation_due

    if trial.eval_episodes <= 0:
        return None
    every = range(trial.eval_interval, trial.steps + 1, trial.eval_interval) if trial.eval_interval > 0 else ()
    due = [s for s in sorted({*every, trial.steps})
           if evaluation_due(s, trial.steps, trial.eval_interval, trial.eval_episodes)]
    have = set(curve_steps(trial))
    if not due or not set(due) <= have:
        return None
    return {"task": trial.task, "method": trial.method, "seed": trial.seed, "steps": trial.steps,
            "env_step": max(have), "evaluations": len(due), "from": "results CSV (no done.json in <state>)"}


def last_row_step(path: Path, trial: Trial) -> int:
    """The last environment step of the trial's rows in a results or learner-statistics CSV (both have task,
    algorithm, seed and env_step columns); -1 for a missing or unreadable file or one without its rows."""
    try:
        with path.open(newline="") as f:
            steps = [int(r["env_step"]) for r in csv.DictReader(f)
                     if (r.get("task"), r.get("algorithm"), r.get("seed")) == (trial.task, trial.algorithm,
                                                                                str(trial.seed))]
    except (OSError, KeyError, TypeError, ValueError, csv.Error):
        return -1
    return max(steps, default=-1)


def publish_rows(trial: Trial, final: bool = False) -> list[Path]:
    """Copy the trial's staged rows (`Trial.staged`) over its files in <out> (`Trial.published`), each file
    where its staged copy reaches at least as far (last env_step) as the published one, or, with `final` (the
    trial is done), where the staged copy exists; atomically (a summary read meanwhile sees either file
    whole). Returns the files replaced. A seed trained again from step 0 thus keeps its earlier rows in <out>
    until the new run passes them, and a study drawn meanwhile never sees a curve shorter than before."""
    done = []
    for staged, out in zip(trial.staged, trial.published):
        if not staged.exists():
            continue
        if not final and last_row_step(staged, trial) < max(0, last_row_step(out, trial)):
            continue  # behind the rows in <out> (or none of its own yet): they stay
        out.parent.mkdir(parents=True, exist_ok=True)
        tmp = out.with_name(out.name + ".publish")
        shutil.copyfile(staged, tmp)
        os.replace(tmp, out)
        done.append(out)
    return done


def stage_rows(trial: Trial) -> None:
    """Before a start of the trial: a fresh one (no checkpoint) begins with no staged rows, leaving the rows
    in <out> where they are (said when there are some); one resuming from a checkpoint keeps its staged rows,
    or, where there are none (a run checkpointed by a study that wrote to <out> itself), starts from a copy
    of the published files, which the session then cuts back to the checkpoint (`RunSession.resume`)."""
    from dac_ros.checkpoint import checkpoint_exists

    if not checkpoint_exists(trial.checkpoint_dir):
        shutil.rmtree(trial.rows_dir, ignore_errors=True)  # rows of a start killed before its checkpoint
        if (last := last_row_step(Path(trial.results), trial)) >= 0:  # (or of a run whose <state> is lost)
            print(f"dac-study: {trial.name}: its CSV has rows to step {last} but {trial.checkpoint_dir} has no "
                  f"checkpoint: trained again from step 0; the rows in {trial.results} stay until the new run "
                  "passes them", flush=True)
        return
    trial.rows_dir.mkdir(parents=True, exist_ok=True)
    for staged, out in zip(trial.staged, trial.published):
        if not staged.exists() and out.exists():
            shutil.copyfile(out, staged)


def _write_json(path: Path, data: dict) -> None:
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(data, indent=1) + "\n")
    os.replace(tmp, path)


# ---- one trial, in a Ray worker ------------------------------------------------------------------------

def _evaluation_observer(trainer_cls, callback) -> dict:
    """The trainer's keyword that calls `callback(EvaluationRecord)` after every evaluation: a RunHooks
    observer (hooks=) where the trainer takes one, else its on_evaluation= callback (the API before the
    session refactor, which a study run from an older snapshot meets)."""
    import inspect

    params = inspect.signature(trainer_cls.__init__).parameters
    if "hooks" in params:
        from dac_ros.hooks import RunHooks

        class Report(RunHooks):
            def on_evaluation(self, record) -> None:
                callback(record)

        return {"hooks": [Report()]}
    return {"on_evaluation": callback} if "on_evaluation" in params else {}


def run_trial(config: dict) -> None:
    """Ray Tune function trainable: train one group of seeds (config["group"]: its trials as dicts, as
    `run_study` hands them; config["trial"]: one trial) with `train_group`, reporting to Tune."""
    import torch
    from ray import tune

    from dac_ros.numerics import flush_denormals

    flush_denormals()  # this thread trains: set before its first tensor op (dac_ros/numerics.py)
    trials = [Trial(**t) for t in (config.get("group") or [config["trial"]])]
    torch.set_num_threads(trials[0].threads)
    train_group(trials, tune.report)


def checkpoint_step(trial: Trial) -> int:
    """The environment step of the trial's checkpoint (0 without one)."""
    from dac_ros.checkpoint import STATE, CheckpointError, checkpoint_exists

    if not checkpoint_exists(trial.checkpoint_dir):
        return 0
    path = Path(trial.checkpoint_dir) / STATE
    try:
        return int(json.loads(path.read_text())["counters"][0])
    except (OSError, ValueError, KeyError, IndexError, TypeError) as e:
        raise CheckpointError(f"{path}: no environment step counter ({e!r})") from None


def _run_config(trial: Trial, results: str | None = None, checkpoint_dir: str | None = None,
                train_stats: str | None = None):
    from dac_ros.config import RunConfig

    return RunConfig(task=trial.task, algorithm=trial.algorithm, seed=trial.seed, total_steps=trial.steps,
                     reward_delay=trial.reward_delay, demos=trial.demos, eval_interval=trial.eval_interval,
                     eval_episodes=trial.eval_episodes, results=results or trial.results,
                     checkpoint_dir=checkpoint_dir or trial.checkpoint_dir,
                     train_stats=train_stats or trial.train_stats, train_stats_interval=trial.train_stats_interval,
                     checkpoint_interval=trial.checkpoint_interval, algo=dict(trial.algo))


def _reporter(seeds: list[int], report, t0: float):
    """A RunHooks observer that calls `report` once every seed of `seeds` has its evaluation at a step: the
    step, the mean return over the seeds (a seed's own with one seed) and each seed's."""
    from dac_ros.hooks import RunHooks

    class Report(RunHooks):
        def __init__(self):
            self.pending: dict[int, dict[int, float]] = {}

        def on_evaluation(self, record) -> None:
            got = self.pending.setdefault(record.env_step, {})
            got[record.seed] = record.mean_return
            if len(got) == len(seeds):
                del self.pending[record.env_step]
                metrics = {"env_step": record.env_step, "mean_return": float(np.mean(list(got.values()))),
                           "elapsed_s": time.time() - t0}
                if len(seeds) > 1:
                    metrics.update({f"return_s{s}": got[s] for s in seeds})
                report(metrics)

    return Report()


def _publisher(trials: list[Trial]):
    """A RunHooks observer that publishes a seed's staged rows (`publish_rows`) after each of its evaluations."""
    from dac_ros.hooks import RunHooks

    by_seed = {t.seed: t for t in trials}

    class Publish(RunHooks):
        def on_evaluation(self, record) -> None:
            if (t := by_seed.get(record.seed)) is not None:
                publish_rows(t)

    return Publish()


def _trainer(trials: list[Trial], report, t0: float):
    """The trainer of these seeds of one cell: one seed, an InProcessTrainer (the single-seed code path);
    several, an EnsembleTrainer, whose members have the seeds' own checkpoint paths. Each writes its rows to
    the seed's staged files (`Trial.staged`), published to <out> after every evaluation."""
    from dac_ros.trainer import InProcessTrainer

    hook, publish = _reporter([t.seed for t in trials], report, t0), _publisher(trials)
    if len(trials) == 1:
        t = trials[0]
        results, stats = (str(p) for p in t.staged)

        def observe(record) -> None:
            publish.on_evaluation(record)
            hook.on_evaluation(record)

        return InProcessTrainer(_run_config(t, results, train_stats=stats),
                                **_evaluation_observer(InProcessTrainer, observe))
    from dac_ros.ensemble import EnsembleTrainer

    first = trials[0]
    for t in trials[1:]:
        same = dataclasses.replace(t, seed=first.seed, results=first.results, checkpoint_dir=first.checkpoint_dir)
        if same != first:
            raise StudyError(f"{t.name} and {first.name} differ in more than seed and paths: not one ensemble")
    seed_dir = first.trial_dir.parent / f"{first.method}_s{{seed}}"
    results, stats = (str(seed_dir / p.relative_to(first.trial_dir)) for p in first.staged)
    ensemble = EnsembleTrainer(_run_config(first, results, str(seed_dir / "ckpt"), stats), [t.seed for t in trials],
                               hooks=[publish, hook])
    for t, m in zip(trials, ensemble.members):
        mine = (str(t.staged[0]), t.checkpoint_dir, str(t.staged[1]))
        if (m.run.results, m.run.checkpoint_dir, m.run.train_stats) != mine:
            ensemble.close()
            raise StudyError(f"{t.name}: the ensemble's paths {m.run.results}, {m.run.checkpoint_dir} are not the "
                             f"trial's {mine[0]}, {mine[1]} (is '{{seed}}' in --out or --state?)")
    return ensemble


def _members(trainer) -> list:
    return list(getattr(trainer, "members", [trainer]))


def lock_trial(t: Trial):
    """An exclusive lock on the trial's directory (`trial.lock`, flock), held while this process trains it:
    two study drivers sharing one Ray cluster and one state directory that planned the same trial would
    otherwise train it twice into one checkpoint. RuntimeError naming the trial and the lock when another
    process holds it. (flock is per host: drivers on several machines need a state directory of their own.)"""
    import fcntl

    path = t.trial_dir / "trial.lock"
    f = open(path, "a")
    try:
        fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        f.close()
        raise RuntimeError(f"{t.name}: another process is training this trial (lock {path} is held); "
                           "two studies on one state directory must not plan the same trial") from None
    return f


def train_group(trials: list[Trial], report=None) -> list[Trial]:
    """`_train_group` with every seed's trial locked (`lock_trial`) until it returns."""
    locks = []
    try:
        for t in trials:
            t.trial_dir.mkdir(parents=True, exist_ok=True)
            locks.append(lock_trial(t))
        return _train_group(trials, report)
    finally:
        for f in locks:
            f.close()


def _train_group(trials: list[Trial], report=None) -> list[Trial]:
    """Train the unfinished seeds of a group (one (task, method), `group_trials`) to their steps, resuming
    each from its checkpoint, and write each seed's done.json; returns the seeds trained.

    The group is the unit of scheduling, its seeds the unit of work: seeds with done.json are skipped (left as
    they are), the others train together, one ensemble (EnsembleTrainer) when they are several. An ensemble
    resumes from one step, so seeds whose checkpoints stand at different steps (a study killed between the
    seeds' checkpoint saves of one step, or one run before with another --ensemble) first catch up: those
    furthest behind train (as an ensemble of their own, or alone) to the next seed's step, and so on, then all
    of them on together. A seed trained alone for a stretch differs from its run in an ensemble at float32
    rounding only (docs/algorithm.md, "Many seeds in one process"). `report(metrics)` gets env_step and
    mean_return (over the seeds) after each evaluation step."""
    from dac_ros.compiled import machine_record
    from dac_ros.evaluation import current_commit

    report = report or (lambda metrics: None)
    for t in trials:
        t.trial_dir.mkdir(parents=True, exist_ok=True)
        Path(t.results).parent.mkdir(parents=True, exist_ok=True)
    todo = [t for t in trials if read_marker(t) is None]  # finished in an earlier study that Tune did not see end
    starts: dict[int, int] = {}
    for t in todo:
        stage_rows(t)
        starts_path = t.trial_dir / "starts.json"
        try:
            before = json.loads(starts_path.read_text())
            starts[t.seed] = int(before.get("starts", 0)) + 1
            history = [h for h in before.get("history", []) if isinstance(h, dict)]
        except (OSError, ValueError, AttributeError):
            starts[t.seed], history = 1, []
        # trainer starts (resumes and retries count), each with the step it starts from and the machine: rows
        # of one trial may come from several machines, whose float32 kernels round differently
        history.append({"start": starts[t.seed], "from_step": checkpoint_step(t), "commit": current_commit(),
                        "at": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()), **machine_record()})
        _write_json(starts_path, {"starts": starts[t.seed], "history": history})
    if not todo:
        return []
    t0 = time.time()
    at = {t.seed: checkpoint_step(t) for t in todo}
    start_step = dict(at)
    while len(set(at.values())) > 1:  # catch up: the seeds furthest behind to the next step of another seed
        low, step = sorted(set(at.values()))[:2]
        behind = [t for t in todo if at[t.seed] == low]
        trainer = _trainer(behind, report, t0)
        try:
            trainer.train(step - low)
        finally:
            trainer.close()
        for t, m in zip(behind, _members(trainer)):
            if m.loop.env_step != step:
                raise RuntimeError(f"{t.name}: caught up to step {m.loop.env_step}, not {step}")
            at[t.seed] = step
    trainer = _trainer(todo, report, t0)
    try:
        trainer.train()
    finally:
        if hasattr(trainer, "close"):
            trainer.close()
    members = _members(trainer)
    for t, m in zip(todo, members):
        if m.loop.env_step < t.steps:
            raise RuntimeError(f"{t.name}: training ended at step {m.loop.env_step} of {t.steps}")
    for t, m in zip(todo, members):
        publish_rows(t, final=True)  # before done.json: a kill between them leaves a CSV that says done itself
        last = m.evaluations[-1] if m.evaluations else None
        # the commit this start's rows carry (the session's, read when it began), not the checkout's HEAD now
        commit = getattr(getattr(m, "session", None), "commit", None) or current_commit()
        marker = {
            "task": t.task, "method": t.method, "algorithm": t.algorithm, "seed": t.seed,
            "steps": t.steps, "env_step": m.loop.env_step, "commit": commit, "starts": starts[t.seed],
            "evaluations": len(m.evaluations), "final_mean_return": last.mean_return if last else None,
            "resumed_from_step": start_step[t.seed], "seconds_this_start": round(time.time() - t0, 1),
            "finished": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()), "algo": t.algo,
            "machine": machine_record(),  # of this last start; starts.json has every start's
        }
        if len(todo) > 1:
            marker["ensemble"] = [u.seed for u in todo]  # the seeds it finished with, in one model
        _write_json(t.marker, marker)
        shutil.rmtree(t.rows_dir, ignore_errors=True)
        if not t.keep_checkpoint:
            shutil.rmtree(t.checkpoint_dir, ignore_errors=True)
    return todo


# ---- the driver ----------------------------------------------------------------------------------------

def _config_name(config: dict) -> str:
    """The group's name (Hopper-v5/dac_s0-2) of a Tune trial's config."""
    items = config.get("group") or [config["trial"]]
    return f"{items[0]['task']}/{items[0]['method']}_s{seed_label([t['seed'] for t in items])}"


def _progress_callback(total: int, skipped: int):
    from ray import tune

    class Progress(tune.Callback):
        """One line per trial event: trials (groups of seeds) done / running / pending / failed."""

        def __init__(self):
            self.done, self.running, self.failed = skipped, set(), set()
            self.t0 = time.time()

        def line(self, event: str) -> None:
            pending = total - self.done - len(self.running) - len(self.failed)
            stamp = time.strftime("%H:%M:%S")
            print(f"[dac-study {stamp}] done {self.done}/{total} | running {len(self.running)} | pending {pending}"
                  f" | failed {len(self.failed)} | {event}", flush=True)

        @staticmethod
        def name(trial) -> str:
            return _config_name(trial.config)

        def on_trial_start(self, iteration, trials, trial, **info):
            self.running.add(trial.trial_id)
            self.line(f"started {self.name(trial)}")

        def on_trial_result(self, iteration, trials, trial, result, **info):
            if "env_step" in result:
                self.line(f"{self.name(trial)} step {result['env_step']} return {result['mean_return']:.1f} "
                          f"({result.get('elapsed_s', 0) / 60:.1f} min)")

        def on_trial_complete(self, iteration, trials, trial, **info):
            self.running.discard(trial.trial_id)
            self.done += 1
            self.line(f"finished {self.name(trial)}")

        def on_trial_recover(self, iteration, trials, trial, **info):
            self.line(f"ERROR in {self.name(trial)}, retrying from its checkpoint")

        def on_trial_error(self, iteration, trials, trial, **info):
            self.running.discard(trial.trial_id)
            self.failed.add(trial.trial_id)
            self.line(f"FAILED {self.name(trial)} (after its retry)")

    return Progress()


def experiment_name(when: float | None = None, host: str | None = None, pid: int | None = None) -> str:
    """Ray Tune's experiment name of one driver: its start (UTC, to the second), host and process id. Two drivers
    started in the same second on one cluster (seen: two `--address` drivers launched together) otherwise share
    the experiment's folders, and each one's artifact sync deletes the other's files."""
    import socket

    stamp = time.strftime("%Y%m%d_%H%M%S", time.gmtime(time.time() if when is None else when))
    host = re.sub(r"[^A-Za-z0-9-]+", "-", host if host is not None else socket.gethostname()).strip("-") or "host"
    return f"study_{stamp}_{host}_{os.getpid() if pid is None else pid}"


def run_study(groups: list[Group] | list[Trial], *, address: str = "", cpus: int | None = None,
              cpus_per_trial: float = 1, gpus_per_trial: float | None = None, max_concurrent: int | None = None,
              retries: int = 1, state: Path, verbose: int = 0) -> int:
    """Run the groups (`group_trials`; a Trial is a group of one) with a seed lacking done.json on Ray Tune,
    one Tune trial per group, each with `cpus_per_trial` CPUs whatever its number of seeds; 0 when every seed
    of the plan is done, 1 otherwise."""
    import logging

    import ray
    from ray import tune

    from dac_ros import study as this  # the trainable by module reference, also when run as __main__

    groups = [g if isinstance(g, Group) else Group((g,)) for g in groups]
    trials = [t for g in groups for t in g.trials]
    todo = [g for g in groups if any(read_marker(t) is None for t in g.trials)]
    skipped = len(groups) - len(todo)
    where = f"(state {state}, results {Path(trials[0].results).parent.parent})"
    if len(groups) == len(trials):  # one seed a trial
        print(f"dac-study: {len(trials)} trials, {skipped} already done, {len(todo)} to run {where}", flush=True)
    else:
        left = sum(read_marker(t) is None for t in trials)
        print(f"dac-study: {len(groups)} trials of {len(trials)} seeds, {skipped} already done, {len(todo)} to run "
              f"({left} seeds) {where}", flush=True)
    if not todo:
        return 0
    threads = str(max(1, int(cpus_per_trial)))
    env_vars = {"OMP_NUM_THREADS": threads, "MKL_NUM_THREADS": threads}
    if os.environ.get("PYTHONPATH"):
        env_vars["PYTHONPATH"] = os.environ["PYTHONPATH"]  # e.g. a snapshot work tree, also on cluster workers
    init = dict(include_dashboard=False, logging_level=logging.WARNING, runtime_env={"env_vars": env_vars})
    if address:
        ray.init(address=address, **init)
    else:  # "local": a Ray of its own, never one another study or `ray start` left on this machine
        # Interpretation: trials run at the study's own priority. Ray's default nices its workers to 15, so a
        # trial beside any other job got a sliver of a core (seen: a 7 s run took 2 min). RAY_worker_niceness
        # set by the user wins.
        os.environ.setdefault("RAY_worker_niceness", "0")
        ray.init(address="local", num_cpus=cpus or os.cpu_count() or 1, **init)
    try:
        if gpus_per_trial is None:  # a GPU fraction where the cluster has GPUs: as many trials per GPU as run at once
            gpus = ray.cluster_resources().get("GPU", 0.0)
            slots = max_concurrent or max(1, int(ray.cluster_resources().get("CPU", 1) // cpus_per_trial))
            gpus_per_trial = min(1.0, gpus / slots) if gpus else 0.0
        resources = {"cpu": cpus_per_trial, "gpu": gpus_per_trial}
        print(f"dac-study: Ray {ray.__version__}, cluster {ray.cluster_resources()}, per trial {resources}, "
              f"at most {max_concurrent or 'as many as fit'} at once", flush=True)

        def dirname(tr) -> str:
            return _config_name(tr.config).replace("/", "_").replace(",", "_")

        tuner = tune.Tuner(
            tune.with_resources(this.run_trial, resources),
            param_space={"group": tune.grid_search([[asdict(t) for t in g.trials] for g in todo])},
            tune_config=tune.TuneConfig(max_concurrent_trials=max_concurrent, trial_name_creator=dirname,
                                        trial_dirname_creator=dirname),
            run_config=tune.RunConfig(
                name=experiment_name(), storage_path=str((state / "tune").resolve()),
                failure_config=tune.FailureConfig(max_failures=retries), verbose=verbose,
                callbacks=[_progress_callback(len(groups), skipped)]))
        grid = tuner.fit()
        errors = {}
        for result in grid:
            if result.error is not None:
                items = result.config.get("group") or [result.config["trial"]]
                for t in items:
                    errors[f"{t['task']}/{t['method']}_s{t['seed']}"] = result.error
    finally:
        ray.shutdown()
    missing = [t.name for t in trials if read_marker(t) is None]
    for name in missing:
        print(f"dac-study: NOT DONE {name}: {errors.get(name, 'no done.json (stopped?)')}", file=sys.stderr)
    unit = "trials" if len(groups) == len(trials) else "seeds"
    print(f"dac-study: {len(trials) - len(missing)}/{len(trials)} {unit} done"
          + (f", {len(missing)} not done" if missing else ""), flush=True)
    return 1 if missing else 0


# ---- results: the CSVs of a study ------------------------------------------------------------------------

def study_points(out: Path):
    """The evaluation rows of <out>/<task>/<method>_s<seed>.csv, each labelled with the file's method
    (the ablations' rows say algorithm dac); PlotError naming a file whose rows disagree with its name."""
    from dac_ros.plots import PlotError, Point, read_points

    points = []
    files = sorted(out.glob("*/*_s*.csv"))
    if not files:
        raise PlotError(f"{out}: no <task>/<method>_s<seed>.csv files")
    for path in files:
        m = re.fullmatch(r"(.+)_s(\d+)\.csv", path.name)
        if not m:
            continue
        method, seed, task = m.group(1), int(m.group(2)), path.parent.name
        for p in read_points(path):
            if p.task != task or p.seed != seed or p.algorithm != METHODS.get(method, (p.algorithm,))[0]:
                raise PlotError(f"{path}: row of {p.task} {p.algorithm} seed {p.seed} in the file of {task} "
                                f"{method} seed {seed}")
            points.append(Point(task, method, seed, p.env_step, p.mean_return))
    return points


def demo_return(task: str) -> tuple[float | None, str]:
    """The demonstrations' mean return of `task`: the shipped bag's recorded mean, else Table 1's."""
    import yaml

    bag = DEMO_BAGS.get(task)
    if bag and (ROOT / bag / "metadata.yaml").is_file():
        meta = yaml.safe_load((ROOT / bag / "metadata.yaml").read_text()) or {}
        value = (meta.get("rosbag2_bagfile_information", {}).get("custom_data") or {}).get("mean_return")
        if value is not None:
            return float(value), "bag"
    from dac_ros.plots import demo_quality

    q = demo_quality(task)
    return q, "Table 1" if q is not None else "-"


def plot_study(out: Path, dpi: int = 100) -> list[Path]:
    """fig1.png (the Fig. 1 methods, one panel per task), fig2.png (HalfCheetah-v5: DAC and its ablations) and
    variants.png (per task with a variant: each variant beside the method it changes), each with the
    demonstrations' mean return (the bag's) dashed; diagnostics.png (the learner's statistics,
    `plot_diagnostics`) when the trials wrote them."""
    from dac_ros.plots import aggregate, plot_learning_curves

    curves = aggregate(study_points(out))
    demo_lines = {c.task: (demo_return(c.task)[0], "demonstrations (bag mean)") for c in curves}
    written = []
    fig1 = [c for c in curves if c.algorithm not in ABLATIONS and c.algorithm not in VARIANTS]
    if fig1:
        written.append(plot_learning_curves([], out / "fig1.png", curves=fig1, dpi=dpi, demo_values=demo_lines,
                                            panel_size=(4.8, 5.0), title="Delayed reward, N = 10"))
    fig2 = [c for c in curves if c.task == "HalfCheetah-v5" and c.algorithm in ("dac", *ABLATIONS)]
    if any(c.algorithm in ABLATIONS for c in fig2):
        written.append(plot_learning_curves([], out / "fig2.png", curves=fig2, dpi=dpi, demo_values=demo_lines,
                                            panel_size=(6.0, 5.0), title="DAC without one KL term, N = 10"))
    variants = [(c.task, c.algorithm) for c in curves if c.algorithm in VARIANTS]
    bases = {(task, METHODS[v][0]) for task, v in variants}
    shown = [c for c in curves if (c.task, c.algorithm) in {*variants, *bases}]
    if variants:
        written.append(plot_learning_curves([], out / "variants.png", curves=shown, dpi=dpi,
                                            demo_values=demo_lines, panel_size=(6.0, 6.0),
                                            title="Labelled variants beside the method each changes"))
    diagnostics = plot_diagnostics(out, dpi)
    if diagnostics is not None:
        written.append(diagnostics)
    profiles = plot_profiles(out, dpi=dpi)
    if profiles is not None:
        written.append(profiles)
    return written


def plot_profiles(out: Path, step: int | None = None, dpi: int = 100) -> Path | None:
    """profiles.png: rliable's performance profiles of the normalised scores at `step` (None: the furthest step up
    to 200k at which a method has seeds on all five paper tasks), over the five tasks and per task, for the methods
    with seeds on all five (dac_ros.study_stats.write_profiles); None if no method has."""
    from dac_ros.plots import _algo_key
    from dac_ros.study_stats import aggregate_matrices, scores_at, write_profiles

    cells = study_cells(out)
    tasks = [t for t in PAPER_TASKS if any(k[0] == t for k in cells)]
    methods = sorted({m for _, m in cells}, key=_algo_key)
    runs = {k: c.runs for k, c in cells.items()}
    demos = {t: demo_return(t)[0] for t in tasks}
    if step is None:
        steps = sorted({s for c in cells.values() for r in c.runs.values() for s in r if s <= 200_000}, reverse=True)
        step = next((s for s in steps if aggregate_matrices(scores_at(runs, demos, s), PAPER_TASKS, methods)), None)
        if step is None:
            return None
    return write_profiles(runs, demos, tasks, methods, step, PAPER_TASKS, out / "profiles.png", dpi=dpi)


DIAGNOSTICS = (("support/replay", "support estimate on replay states (Eq. 15)"),
               ("kl_reward", "augmented reward (Eq. 9, clipped)"), ("log_ratio", "log D/(1-D) ~ log pi/pi_E"),
               ("policy/log_std", "policy log std (mean)"), ("entropy", "policy entropy estimate (SAC)"),
               ("q_mean", "mean Q on replay"))
"""The learner statistics of diagnostics.png (dac_ros/train_stats.py names), each with its panel's label."""


def train_stats_curves(out: Path) -> dict[tuple[str, str, str], tuple[np.ndarray, np.ndarray, np.ndarray, int]]:
    """{(task, method, stat): (steps, mean over seeds, sample std over seeds (ddof = 1; NaN for one seed), seeds)}
    from <out>/<task>/train/*.csv: over the seeds that reach the cell's furthest step of the statistic (a seed still
    behind is left out, not allowed to cut the curve short), at the steps each of them has; PlotError naming a
    file that does not parse."""
    from dac_ros.plots import PlotError
    from dac_ros.study_stats import sample_std
    from dac_ros.train_stats import read_train_stats

    per_seed: dict[tuple[str, str, str], list[tuple[np.ndarray, np.ndarray]]] = {}
    for path in sorted(out.glob("*/train/*_s*.csv")):
        m = re.fullmatch(r"(.+)_s(\d+)\.csv", path.name)
        if not m:
            continue
        task = path.parent.parent.name
        try:
            stats = read_train_stats(path)
        except (OSError, ValueError) as e:
            raise PlotError(str(e)) from None
        for stat, (steps, means) in stats.items():
            per_seed.setdefault((task, m.group(1), stat), []).append((steps, means))
    curves = {}
    for key, runs in per_seed.items():
        last = max((int(s.max()) for s, _ in runs if len(s)), default=None)
        runs = [(s, v) for s, v in runs if len(s) and int(s.max()) == last]
        if not runs:
            continue
        common = sorted(set.intersection(*(set(s.tolist()) for s, _ in runs)))
        if not common:
            continue
        vals = np.array([[dict(zip(s.tolist(), v.tolist()))[t] for t in common] for s, v in runs])
        curves[key] = (np.array(common), vals.mean(0), sample_std(vals, axis=0), len(runs))
    return curves


def plot_diagnostics(out: Path, dpi: int = 100) -> Path | None:
    """diagnostics.png: per task (columns) the learner statistics of DIAGNOSTICS (rows) over training, for every
    method that reports them: the mean over the seeds that reach the furthest logged step (`train_stats_curves`)
    with a band of one sample standard deviation (ddof = 1) among them; one legend per task under its column, with
    each method's seeds; None without train/ data."""
    from dac_ros.plots import COLORS, LABELS, _algo_key, _task_key

    curves = train_stats_curves(out)
    stats = [(k, label) for k, label in DIAGNOSTICS if any(key[2] == k for key in curves)]
    if not stats:
        return None
    tasks = sorted({key[0] for key in curves}, key=_task_key)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(stats), len(tasks), figsize=(4.6 * len(tasks), 2.9 * len(stats) + 2.4), dpi=dpi,
                             squeeze=False, layout="constrained")
    for col, task in enumerate(tasks):
        handles: dict[str, Any] = {}
        seeds: dict[str, set[int]] = {}
        for row, (stat, label) in enumerate(stats):
            ax = axes[row][col]
            for method in sorted({k[1] for k in curves if k[0] == task and k[2] == stat}, key=_algo_key):
                steps, mean, std, n = curves[(task, method, stat)]
                color = COLORS.get(method, "0.3")
                (line,) = ax.plot(steps, mean, color=color, lw=1.5,
                                  marker="o" if len(steps) < 3 else None, ms=3)  # a lone window is visible too
                if n > 1:
                    ax.fill_between(steps, mean - std, mean + std, color=color, alpha=0.2, lw=0)
                handles.setdefault(method, line)
                seeds.setdefault(method, set()).add(n)
            if row == 0:
                ax.set_title(task, fontsize=13)
            if col == 0:
                ax.set_ylabel(label, fontsize=10)
            ax.tick_params(labelsize=9)
            ax.grid(alpha=0.3)
            ax.ticklabel_format(axis="x", style="sci", scilimits=(0, 3))
        axes[-1][col].set_xlabel("environment steps", fontsize=10)
        if handles:
            names = [f"{LABELS.get(m, m)} (n={'-'.join(str(k) for k in sorted({min(seeds[m]), max(seeds[m])}))})"
                     for m in handles]
            axes[-1][col].legend(list(handles.values()), names, fontsize=10, loc="upper center",
                                 bbox_to_anchor=(0.5, -0.32), frameon=False)
    fig.suptitle("Learner statistics over training (5k-step windows). Line: mean over the n seeds (legend) that "
                 "reach the furthest logged step; band: ± 1 sample std (ddof = 1) over them (none for n = 1)",
                 fontsize=13)
    path = out / "diagnostics.png"
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path


def _interp_auc(steps: np.ndarray, values: np.ndarray, start: int, end: int) -> float:
    """Mean over [start, end] of the piecewise-linear curve through (steps, values)."""
    grid = np.unique(np.concatenate([steps[(steps > start) & (steps < end)], [start, end]]))
    v = np.interp(grid, steps, values)
    return float(np.sum((v[1:] + v[:-1]) * np.diff(grid)) / 2 / (end - start))


@dataclass
class Cell:
    task: str
    method: str
    runs: dict[int, dict[int, float]]  # seed -> env_step -> mean_return

    def at(self, step: int) -> np.ndarray:
        return np.array([r[step] for r in self.runs.values() if step in r and math.isfinite(r[step])])

    def complete(self, budget: int) -> list[int]:
        return sorted(s for s, r in self.runs.items() if max(r) >= budget)


def study_cells(out: Path) -> dict[tuple[str, str], Cell]:
    cells: dict[tuple[str, str], Cell] = {}
    for p in study_points(out):  # a row repeated by a resumed run counts once (the last)
        cell = cells.setdefault((p.task, p.algorithm), Cell(p.task, p.algorithm, {}))  # algorithm: the method
        cell.runs.setdefault(p.seed, {})[p.env_step] = p.mean_return
    return cells


def _k(step: int) -> str:
    """50000 -> '50k', 1500 -> '1.5k'."""
    return f"{step / 1000:g}k"


def _fmt(vals: np.ndarray, digits: int = 0) -> str:
    """'mean ± sample std (n)'; 'mean ± – (1)' for one value (the sample std needs two)."""
    from dac_ros.study_stats import sample_std

    if not len(vals):
        return "–"
    sd = sample_std(vals)
    return f"{vals.mean():.{digits}f} ± " + (f"{sd:.{digits}f}" if np.isfinite(sd) else "–") + f" ({len(vals)})"


def _auc(cell: Cell, budget: int, start: int, demo: float | None) -> np.ndarray:
    """Per complete seed: the mean evaluation return over [start, budget] (the area under the curve over
    its width) divided by the demonstrations' mean return."""
    out = []
    for seed in cell.complete(budget):
        r = cell.runs[seed]
        steps = np.array(sorted(s for s in r if s <= budget))
        out.append(_interp_auc(steps, np.array([r[s] for s in steps]), start, budget) / (demo or 1.0))
    return np.array(out)


def summary_markdown(out: Path, budget: int = 200_000, at: tuple[int, ...] = SUMMARY_STEPS,
                     commands: list[str] | None = None, reference: str = "dac_plus",
                     reps: int | None = None) -> str:
    """The generated part of README.md: returns at `at`, normalised AUC, IQM and mean with bootstrap CIs, the
    probability of improvement of `reference` (dac where the data has none of it) over each method, DAC's rank,
    seeds per cell. The same CSVs give the same text, byte for byte (no clock; the bootstrap is seeded)."""
    from dac_ros.plots import LABELS, _algo_key, _task_key
    from dac_ros.study_stats import BOOTSTRAP_REPS, stats_markdown

    cells = study_cells(out)
    tasks = sorted({t for t, _ in cells}, key=_task_key)
    methods = sorted({m for _, m in cells}, key=_algo_key)
    label = {**LABELS}
    lines = [f"Generated by `dac-study summary` from the CSVs of this folder (budget {budget:,} steps).", ""]
    lines += ["### Evaluation return, mean ± sample std (ddof = 1) over seeds (seeds)", "",
              "| task | method | " + " | ".join(_k(s) for s in at) + " | normalised AUC |",
              "|---|---|" + "---|" * (len(at) + 1)]
    eval_start = {}
    for task in tasks:
        demo, _ = demo_return(task)
        first = min((min(r) for (t, _), c in cells.items() if t == task for r in c.runs.values()), default=0)
        eval_start[task] = first
        for method in methods:
            c = cells.get((task, method))
            if c is None:
                continue
            auc = _auc(c, budget, first, demo)
            lines.append(f"| {task} | {label.get(method, method)} | " + " | ".join(_fmt(c.at(s)) for s in at)
                         + f" | {_fmt(auc, 2)} |")
    lines += ["", f"Normalised AUC: per seed that reached {budget:,} steps, the area under its evaluation curve "
              f"(linear between evaluations) from the first evaluation (step {min(eval_start.values()):,}) to "
              f"{budget:,}, divided by that width (the mean return over training) and by the demonstrations' mean "
              "return (the shipped bag's, else Table 1's; 1.0 = demonstrator level all along); mean ± sample std "
              "(ddof = 1; – for one seed) over those seeds (seeds)."]
    lines += stats_markdown({k: c.runs for k, c in cells.items()}, {t: demo_return(t)[0] for t in tasks}, tasks,
                            methods, at, budget, label, PAPER_TASKS, reference=reference,
                            reps=BOOTSTRAP_REPS if reps is None else reps)
    lines += [""]
    lines += ["### DAC's rank", "", "| task | step | rank by mean return | best | rank by AUC |",
              "|---|---|---|---|---|"]
    notes = []
    for task in tasks:
        main = [m for m in methods if m in (*FIG1_METHODS, *MODERN) and (task, m) in cells]
        if "dac" not in main or len(main) < 2:
            lines.append(f"| {task} | – | – (DAC and at least one baseline needed) | – | – |")
            continue
        common = [s for s in sorted({s for m in main for r in cells[(task, m)].runs.values() for s in r})
                  if all(len(cells[(task, m)].at(s)) for m in main)]
        if not common:
            lines.append(f"| {task} | – | – (no step every method reached) | – | – |")
            continue
        step = common[-1]
        means = {m: float(cells[(task, m)].at(step).mean()) for m in main}
        order = sorted(main, key=lambda m: -means[m])
        rank = order.index("dac") + 1
        demo, _ = demo_return(task)
        aucs = {m: _auc(cells[(task, m)], budget, eval_start[task], demo) for m in main}
        auc_rank = "–"
        if all(len(a) for a in aucs.values()):
            auc_order = sorted(main, key=lambda m: -float(aucs[m].mean()))
            auc_rank = f"{auc_order.index('dac') + 1} of {len(main)}"
        best = order[0]
        lines.append(f"| {task} | {_k(step)} | {rank} of {len(main)} | {label.get(best, best)} "
                     f"({means[best]:.0f}) | {auc_rank} |")
        if rank != 1:
            notes.append(f"- {task}: DAC is not first at {_k(step)}; {label.get(best, best)} leads with "
                         f"{means[best]:.0f} against DAC's {means['dac']:.0f}.")
    if notes:
        lines += ["", *notes]
    lines += ["", "### Seeds per cell (complete to the budget; + partial, with the last step of the furthest)", "",
              "| task | " + " | ".join(label.get(m, m) for m in methods) + " |", "|---|" + "---|" * len(methods)]
    for task in tasks:
        row = []
        for m in methods:
            c = cells.get((task, m))
            if c is None:
                row.append("–")
                continue
            done = c.complete(budget)
            partial = [s for s in c.runs if s not in done]
            row.append(f"{len(done)}" + (f" + {len(partial)} (to {_k(max(max(c.runs[s]) for s in partial))})"
                                        if partial else ""))
        lines.append(f"| {task} | " + " | ".join(row) + " |")
    lines += _diagnostics_table(out, at, label)
    lines += ["", "Demonstrations' mean return per task (dashed in the figures): " + ", ".join(
        f"{t} {demo_return(t)[0]:.0f} ({demo_return(t)[1]})" for t in tasks if demo_return(t)[0] is not None) + "."]
    if commands:
        lines += ["", "### Commands", "", "```", *commands, "```"]
    return "\n".join(lines)


SUMMARY_STATS = (("policy/log_std", "policy log std"), ("support/replay", "support on replay states"),
                 ("kl_reward", "KL reward"), ("entropy", "entropy (SAC)"))
"""The learner statistics of the summary's diagnostics table (a subset of DIAGNOSTICS)."""


def _diagnostics_table(out: Path, at: tuple[int, ...], label: dict[str, str]) -> list[str]:
    """Markdown lines: per task, method and statistic of SUMMARY_STATS the mean over seeds (seeds) of the 5k-step
    window ending at each step of `at`; [] without train/ data."""
    curves = train_stats_curves(out)
    keys = sorted({(t, m, k) for t, m, k in curves if k in dict(SUMMARY_STATS)})
    if not keys:
        return []
    from dac_ros.plots import _algo_key, _task_key

    lines = ["", "### Learner statistics (`<task>/train/`; mean over seeds of the window ending at the step)", "",
             "| task | method | statistic | " + " | ".join(_k(s) for s in at) + " |",
             "|---|---|---|" + "---|" * len(at)]
    order = [k for k, _ in SUMMARY_STATS]
    for t, m, k in sorted(keys, key=lambda x: (_task_key(x[0]), _algo_key(x[1]), order.index(x[2]))):
        steps, mean, _, n = curves[(t, m, k)]
        at_step = dict(zip(steps.tolist(), mean.tolist()))
        cells = [f"{at_step[s]:.3g} ({n})" if s in at_step else "–" for s in at]
        lines.append(f"| {t} | {label.get(m, m)} | {dict(SUMMARY_STATS)[k]} | " + " | ".join(cells) + " |")
    return lines


DEFAULT_COMMANDS = [
    "# the whole study (resumes; finished trials are skipped), then the figures and these tables",
    "dac-study --tasks all --methods all --seeds 0-4 --steps 200000 --order cheap-first",
    "dac-study plot && dac-study summary",
    "# any cell alone, e.g. POfD on Walker2d-v5, seed 3",
    "dac-study --tasks Walker2d-v5 --methods pofd --seeds 3 --steps 200000",
    "# a finished cell again, into another folder (a seed whose CSV here is complete counts as done)",
    "dac-study --tasks Hopper-v5 --methods dac --seeds 0-2 --steps 200000 --ensemble 3 \\\n"
    "    --out runs/repro --state runs/repro/state",
]


def write_summary(out: Path, budget: int = 200_000, at: tuple[int, ...] = SUMMARY_STEPS,
                  commands: list[str] | None = None, reference: str = "dac_plus", reps: int | None = None,
                  dpi: int = 100) -> Path:
    """Replace the part of <out>/README.md between the markers (created with them when absent); write
    <out>/profiles.png (`plot_profiles`)."""
    readme = out / "README.md"
    body = summary_markdown(out, budget, at, DEFAULT_COMMANDS if commands is None else commands, reference, reps)
    plot_profiles(out, budget, dpi)
    block = f"{BEGIN}\n{body}\n{END}"
    text = readme.read_text() if readme.exists() else "# The study of Fig. 1 and Fig. 2\n\n"
    if BEGIN in text and END in text:
        head, rest = text.split(BEGIN, 1)
        text = head + block + rest.split(END, 1)[1]
    else:
        text = text.rstrip("\n") + "\n\n" + block + "\n"
    out.mkdir(parents=True, exist_ok=True)
    readme.write_text(text)
    return readme


# ---- command line ----------------------------------------------------------------------------------------

def _demos_arg(items: list[str]) -> dict[str, str]:
    out = {}
    for item in items:
        task, sep, path = item.partition("=")
        if not sep or not task or not path:
            raise StudyError(f"--demos {item!r}: expected TASK=PATH")
        out[task] = path
    return out


class _HelpFormatter(argparse.ArgumentDefaultsHelpFormatter, argparse.RawDescriptionHelpFormatter):
    """Every option's default in its help (unless the help states it, or it is an empty list or a flag's False);
    the description and epilog as written."""

    def _get_help_string(self, action):
        if "(default:" in (action.help or "") or action.default in ([], False):
            return action.help
        return super()._get_help_string(action)


SUBCOMMANDS = {
    "summary": "the tables of <out>/README.md (between its markers) from the CSVs, printed",
    "plot": "fig1.png, fig2.png, variants.png and diagnostics.png in <out> from the CSVs",
}
"""dac-study's subcommands beside running the study (no subcommand)."""


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] in SUBCOMMANDS:
        cmd = argv.pop(0)
        p = argparse.ArgumentParser(prog=f"dac-study {cmd}", description=SUBCOMMANDS[cmd],
                                    formatter_class=_HelpFormatter)
        p.add_argument("--out", default=DEFAULT_OUT, help="the study's results folder (<out>/<task>/*.csv)")
        p.add_argument("--steps", type=int, default=200_000, help="the budget (summary: complete seeds, AUC end)")
        p.add_argument("--dpi", type=int, default=100, help="plot: resolution of the saved figures")
        p.add_argument("--reference", default="dac_plus", help="summary: the method of the probability-of-"
                       "improvement table (dac where the data has none of it)")
        a = p.parse_args(argv)
        from dac_ros.plots import PlotError

        try:
            if cmd == "plot":
                for path in plot_study(Path(a.out), a.dpi):
                    print(path)
            else:
                at = tuple(s for s in SUMMARY_STEPS if s <= a.steps) or (a.steps,)
                print(write_summary(Path(a.out), a.steps, at, reference=a.reference, dpi=a.dpi))
        except PlotError as e:
            print(f"dac-study {cmd}: {e}", file=sys.stderr)
            return 2
        return 0

    p = argparse.ArgumentParser(
        prog="dac-study", usage="dac-study [summary | plot] [options]", description=__doc__.split("\n\n")[0],
        formatter_class=_HelpFormatter,
        epilog="subcommands (each with its own --help):\n" + "\n".join(
            f"  dac-study {name:<8} {text}" for name, text in SUBCOMMANDS.items())
        + "\nwithout a subcommand: run (or resume) the study of the options above.")
    p.add_argument("--tasks", default=",".join(PAPER_TASKS), help="comma-separated, or 'all' (the five)")
    p.add_argument("--methods", default="all", help=f"comma-separated of {', '.join(METHODS)}, or 'all' (all but "
                   f"the variants: {', '.join(VARIANTS)}; and {', '.join(MODERN)})")
    p.add_argument("--seeds", default="0-4", metavar="A-B|A,B,..", help="the seeds of every (task, method) cell")
    p.add_argument("--steps", type=int, default=200_000, help="environment steps of each trial (Fig. 1: 200k)")
    p.add_argument("--out", default=DEFAULT_OUT, help="results: <out>/<task>/<method>_s<seed>.csv")
    p.add_argument("--state", default=DEFAULT_STATE, help="checkpoints (<state>/<task>/<method>_s<seed>/ckpt/), "
                   "done.json markers, Tune's files")
    p.add_argument("--address", default="", help="join this Ray cluster (default: an embedded local Ray)")
    p.add_argument("--cpus", type=int, default=0, help="CPUs of the embedded Ray (default: all)")
    p.add_argument("--cpus-per-trial", type=float, default=1, help="CPUs each trial gets (and its torch threads)")
    p.add_argument("--gpus-per-trial", default="auto", help="a fraction, or auto (shared by the trials at once)")
    p.add_argument("--max-concurrent", type=int, default=0, help="trials at once (0: as many as fit)")
    p.add_argument("--order", default="seed-major", choices=("seed-major", "cheap-first"),
                   help="seed-major: every cell's seed 0 first, then seed 1, ...; cheap-first: the cheapest "
                        "methods first, three seeds a cell before any fourth")
    p.add_argument("--ensemble", type=int, default=1, metavar="N",
                   help="up to N seeds of a (task, method) per trial, trained as one model (sac, dac and the "
                        "ablations; other methods one seed a trial); 1: one seed a trial")
    p.add_argument("--ablation-tasks", default="HalfCheetah-v5", help="tasks of dac_no_kl_* ('all': every task)")
    p.add_argument("--set", nargs="*", action="extend", default=[], metavar="[METHOD:]FIELD=VALUE",
                   help="algorithm config overrides, e.g. hidden=[32,32] dac:rnd_epochs=5")
    p.add_argument("--demos", nargs="*", action="extend", default=[], metavar="TASK=PATH",
                   help="demonstrations of a task (default: the shipped bags of the five tasks)")
    p.add_argument("--reward-delay", type=int, default=10, help="N: the delayed reward window (Section 5.1)")
    p.add_argument("--eval-interval", type=int, default=10_000, help="environment steps between evaluations")
    p.add_argument("--eval-episodes", type=int, default=10, help="episodes per evaluation (Section 5.1)")
    p.add_argument("--checkpoint-interval", type=int, default=10_000, help="environment steps between checkpoints")
    p.add_argument("--train-stats-interval", type=int, default=5_000,
                   help="environment steps per window of the learner's statistics (<out>/<task>/train/)")
    p.add_argument("--retries", type=int, default=1, help="retries of a failed trial (from its checkpoint)")
    p.add_argument("--keep-checkpoints", action="store_true", help="keep the checkpoint of a finished trial")
    p.add_argument("--dry-run", action="store_true", help="print the trials in order and exit")
    p.add_argument("--verbose", type=int, default=0, help="Ray Tune's own reporter (0: only dac-study's lines)")
    a = p.parse_args(argv)
    try:
        tasks = _names(a.tasks, PAPER_TASKS, "tasks")
        methods = _names(a.methods, [m for m in METHODS if m not in VARIANTS and m not in MODERN], "methods")
        gpus = None if a.gpus_per_trial == "auto" else float(a.gpus_per_trial)
        trials = plan(tasks, methods, parse_seeds(a.seeds), a.steps, Path(a.out), Path(a.state),
                      ablation_tasks=_names(a.ablation_tasks, ["all"], "ablation-tasks"), order=a.order,
                      sets=a.set, demos=_demos_arg(a.demos), reward_delay=a.reward_delay,
                      eval_interval=a.eval_interval, eval_episodes=a.eval_episodes,
                      checkpoint_interval=a.checkpoint_interval, train_stats_interval=a.train_stats_interval,
                      threads=max(1, int(a.cpus_per_trial)),
                      keep_checkpoint=a.keep_checkpoints)
        groups = group_trials(trials, a.ensemble, a.order)
    except (StudyError, ValueError) as e:
        print(f"dac-study: {e}", file=sys.stderr)
        return 2
    if a.dry_run:
        for g in groups:
            done = [t.seed for t in g.trials if read_marker(t)]
            mark = "" if not done else "  (done)" if len(done) == len(g.trials) else f"  (done: s{seed_label(done)})"
            print(f"{g.name}{mark}  {g.trials[0].algo or ''}")
        return 0
    return run_study(groups, address=a.address, cpus=a.cpus or None, cpus_per_trial=a.cpus_per_trial,
                     gpus_per_trial=gpus, max_concurrent=a.max_concurrent or None, retries=a.retries,
                     state=Path(a.state), verbose=a.verbose)


if __name__ == "__main__":
    sys.exit(main())
