"""The study's driver (dac-study, experiments/study.py): one trial or one group of seeds in a Ray worker, the
in-process trainer with its checkpoint and rows, and the Ray Tune run over the plan."""

from __future__ import annotations

import dataclasses
import json
import os
import re
import shutil
import sys
import time
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from dac_ros.experiments.plan import (
    Group,
    StudyError,
    Trial,
    publish_rows,
    read_marker,
    seed_label,
    stage_rows,
    write_json,
)

# ---- one trial, in a Ray worker ------------------------------------------------------------------------


def _evaluation_observer(trainer_cls, callback) -> dict:
    """The trainer's keyword that calls `callback(EvaluationRecord)` after every evaluation: a RunHooks
    observer (hooks=) where the trainer takes one, else its on_evaluation= callback (the API before the
    session refactor, which a study run from an older snapshot meets)."""
    import inspect

    params = inspect.signature(trainer_cls.__init__).parameters
    if "hooks" in params:
        from dac_ros.run.hooks import RunHooks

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
    from dac_ros.run.checkpoint import STATE, CheckpointError, checkpoint_exists

    if not checkpoint_exists(trial.checkpoint_dir):
        return 0
    path = Path(trial.checkpoint_dir) / STATE
    try:
        return int(json.loads(path.read_text())["counters"][0])
    except (OSError, ValueError, KeyError, IndexError, TypeError) as e:
        raise CheckpointError(f"{path}: no environment step counter ({e!r})") from None


def _run_config(
    trial: Trial, results: str | None = None, checkpoint_dir: str | None = None, train_stats: str | None = None
):
    from dac_ros.config import RunConfig

    return RunConfig(
        task=trial.task,
        algorithm=trial.algorithm,
        seed=trial.seed,
        total_steps=trial.steps,
        reward_delay=trial.reward_delay,
        demos=trial.demos,
        eval_interval=trial.eval_interval,
        eval_episodes=trial.eval_episodes,
        results=results or trial.results,
        checkpoint_dir=checkpoint_dir or trial.checkpoint_dir,
        train_stats=train_stats or trial.train_stats,
        train_stats_interval=trial.train_stats_interval,
        checkpoint_interval=trial.checkpoint_interval,
        algo=dict(trial.algo),
    )


def _reporter(seeds: list[int], report, t0: float):
    """A RunHooks observer that calls `report` once every seed of `seeds` has its evaluation at a step: the
    step, the mean return over the seeds (a seed's own with one seed) and each seed's."""
    from dac_ros.run.hooks import RunHooks

    class Report(RunHooks):
        def __init__(self):
            self.pending: dict[int, dict[int, float]] = {}

        def on_evaluation(self, record) -> None:
            got = self.pending.setdefault(record.env_step, {})
            got[record.seed] = record.mean_return
            if len(got) == len(seeds):
                del self.pending[record.env_step]
                metrics = {
                    "env_step": record.env_step,
                    "mean_return": float(np.mean(list(got.values()))),
                    "elapsed_s": time.time() - t0,
                }
                if len(seeds) > 1:
                    metrics.update({f"return_s{s}": got[s] for s in seeds})
                report(metrics)

    return Report()


def _publisher(trials: list[Trial]):
    """A RunHooks observer that publishes a seed's staged rows (`publish_rows`) after each of its evaluations."""
    from dac_ros.run.hooks import RunHooks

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
    from dac_ros.run.trainer import InProcessTrainer

    hook, publish = _reporter([t.seed for t in trials], report, t0), _publisher(trials)
    if len(trials) == 1:
        t = trials[0]
        results, stats = (str(p) for p in t.staged)

        def observe(record) -> None:
            publish.on_evaluation(record)
            hook.on_evaluation(record)

        return InProcessTrainer(
            _run_config(t, results, train_stats=stats), **_evaluation_observer(InProcessTrainer, observe)
        )
    from dac_ros.run.ensemble import EnsembleTrainer

    first = trials[0]
    for t in trials[1:]:
        same = dataclasses.replace(t, seed=first.seed, results=first.results, checkpoint_dir=first.checkpoint_dir)
        if same != first:
            raise StudyError(f"{t.name} and {first.name} differ in more than seed and paths: not one ensemble")
    seed_dir = first.trial_dir.parent / f"{first.method}_s{{seed}}"
    results, stats = (str(seed_dir / p.relative_to(first.trial_dir)) for p in first.staged)
    ensemble = EnsembleTrainer(
        _run_config(first, results, str(seed_dir / "ckpt"), stats), [t.seed for t in trials], hooks=[publish, hook]
    )
    for t, m in zip(trials, ensemble.members):
        mine = (str(t.staged[0]), t.checkpoint_dir, str(t.staged[1]))
        if (m.run.results, m.run.checkpoint_dir, m.run.train_stats) != mine:
            ensemble.close()
            raise StudyError(
                f"{t.name}: the ensemble's paths {m.run.results}, {m.run.checkpoint_dir} are not the "
                f"trial's {mine[0]}, {mine[1]} (is '{{seed}}' in --out or --state?)"
            )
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
        raise RuntimeError(
            f"{t.name}: another process is training this trial (lock {path} is held); "
            "two studies on one state directory must not plan the same trial"
        ) from None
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
    seeds' checkpoint saves of one step, or one run before with another --ensemble) first catch up
    (`dac_ros.run.ensemble.catch_up`: those furthest behind train to the next seed's step, and so on), then all
    of them on together. `report(metrics)` gets env_step and
    mean_return (over the seeds) after each evaluation step."""
    from dac_ros.machine import machine_record
    from dac_ros.run.ensemble import catch_up
    from dac_ros.run.evaluation import current_commit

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
        history.append(
            {
                "start": starts[t.seed],
                "from_step": checkpoint_step(t),
                "commit": current_commit(),
                "at": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
                **machine_record(),
            }
        )
        write_json(starts_path, {"starts": starts[t.seed], "history": history})
    if not todo:
        return []
    t0 = time.time()
    at = {t.seed: checkpoint_step(t) for t in todo}
    start_step = dict(at)
    by_seed = {t.seed: t for t in todo}

    def train_behind(seeds: list[int], steps: int) -> dict[int, int]:
        behind = [by_seed[s] for s in seeds]
        trainer = _trainer(behind, report, t0)
        try:
            trainer.train(steps)
        finally:
            trainer.close()
        return {t.seed: m.loop.env_step for t, m in zip(behind, _members(trainer))}

    catch_up(at, train_behind)  # seeds at different checkpoint steps first reach one step (dac_ros/run/ensemble.py)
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
            "task": t.task,
            "method": t.method,
            "algorithm": t.algorithm,
            "seed": t.seed,
            "steps": t.steps,
            "env_step": m.loop.env_step,
            "commit": commit,
            "starts": starts[t.seed],
            "evaluations": len(m.evaluations),
            "final_mean_return": last.mean_return if last else None,
            "resumed_from_step": start_step[t.seed],
            "seconds_this_start": round(time.time() - t0, 1),
            "finished": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            "algo": t.algo,
            "machine": machine_record(),  # of this last start; starts.json has every start's
        }
        if len(todo) > 1:
            marker["ensemble"] = [u.seed for u in todo]  # the seeds it finished with, in one model
        write_json(t.marker, marker)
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
            print(
                f"[dac-study {stamp}] done {self.done}/{total} | running {len(self.running)} | pending {pending}"
                f" | failed {len(self.failed)} | {event}",
                flush=True,
            )

        @staticmethod
        def name(trial) -> str:
            return _config_name(trial.config)

        def on_trial_start(self, iteration, trials, trial, **info):
            self.running.add(trial.trial_id)
            self.line(f"started {self.name(trial)}")

        def on_trial_result(self, iteration, trials, trial, result, **info):
            if "env_step" in result:
                self.line(
                    f"{self.name(trial)} step {result['env_step']} return {result['mean_return']:.1f} "
                    f"({result.get('elapsed_s', 0) / 60:.1f} min)"
                )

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


FORWARDED_ENV = ("PYTHONPATH", "DAC_MKL_DISPATCH", "DAC_FLUSH_DENORMAL")
"""The driver's variables a trial's worker gets as they are: the code's path (e.g. a snapshot work tree) and the
learner's float modes (dac_ros/mkl.py, dac_ros/numerics.py), so every trial of a study computes alike, on a
cluster's workers too."""


def worker_env(cpus_per_trial: float) -> dict[str, str]:
    """The environment variables of each trial's Ray worker: its BLAS/OpenMP threads and FORWARDED_ENV."""
    threads = str(max(1, int(cpus_per_trial)))
    env = {"OMP_NUM_THREADS": threads, "MKL_NUM_THREADS": threads}
    env.update({name: os.environ[name] for name in FORWARDED_ENV if os.environ.get(name)})
    return env


def run_study(
    groups: list[Group] | list[Trial],
    *,
    address: str = "",
    cpus: int | None = None,
    cpus_per_trial: float = 1,
    gpus_per_trial: float | None = None,
    max_concurrent: int | None = None,
    retries: int = 1,
    state: Path,
    verbose: int = 0,
) -> int:
    """Run the groups (`group_trials`; a Trial is a group of one) with a seed lacking done.json on Ray Tune,
    one Tune trial per group, each with `cpus_per_trial` CPUs whatever its number of seeds; 0 when every seed
    of the plan is done, 1 otherwise."""
    import logging

    import ray
    from ray import tune

    groups = [g if isinstance(g, Group) else Group((g,)) for g in groups]
    trials = [t for g in groups for t in g.trials]
    todo = [g for g in groups if any(read_marker(t) is None for t in g.trials)]
    skipped = len(groups) - len(todo)
    where = f"(state {state}, results {Path(trials[0].results).parent.parent})"
    if len(groups) == len(trials):  # one seed a trial
        print(f"dac-study: {len(trials)} trials, {skipped} already done, {len(todo)} to run {where}", flush=True)
    else:
        left = sum(read_marker(t) is None for t in trials)
        print(
            f"dac-study: {len(groups)} trials of {len(trials)} seeds, {skipped} already done, {len(todo)} to run "
            f"({left} seeds) {where}",
            flush=True,
        )
    if not todo:
        return 0
    init: dict[str, Any] = dict(
        include_dashboard=False, logging_level=logging.WARNING, runtime_env={"env_vars": worker_env(cpus_per_trial)}
    )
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
        print(
            f"dac-study: Ray {ray.__version__}, cluster {ray.cluster_resources()}, per trial {resources}, "
            f"at most {max_concurrent or 'as many as fit'} at once",
            flush=True,
        )

        def dirname(tr) -> str:
            return _config_name(tr.config).replace("/", "_").replace(",", "_")

        tuner = tune.Tuner(
            tune.with_resources(run_trial, resources),  # by module reference: driver is never __main__
            param_space={"group": tune.grid_search([[asdict(t) for t in g.trials] for g in todo])},
            tune_config=tune.TuneConfig(
                max_concurrent_trials=max_concurrent, trial_name_creator=dirname, trial_dirname_creator=dirname
            ),
            run_config=tune.RunConfig(
                name=experiment_name(),
                storage_path=str((state / "tune").resolve()),
                failure_config=tune.FailureConfig(max_failures=retries),
                verbose=verbose,
                callbacks=[_progress_callback(len(groups), skipped)],
            ),
        )
        grid = tuner.fit()
        errors = {}
        for result in (grid[i] for i in range(len(grid))):  # (ResultGrid: indexable, not declared iterable)
            if result.error is not None:
                assert result.config is not None  # a trial's result carries its config
                items = result.config.get("group") or [result.config["trial"]]
                for t in items:
                    errors[f"{t['task']}/{t['method']}_s{t['seed']}"] = result.error
    finally:
        ray.shutdown()
    missing = [t.name for t in trials if read_marker(t) is None]
    for name in missing:
        print(f"dac-study: NOT DONE {name}: {errors.get(name, 'no done.json (stopped?)')}", file=sys.stderr)
    unit = "trials" if len(groups) == len(trials) else "seeds"
    print(
        f"dac-study: {len(trials) - len(missing)}/{len(trials)} {unit} done"
        + (f", {len(missing)} not done" if missing else ""),
        flush=True,
    )
    return 1 if missing else 0
