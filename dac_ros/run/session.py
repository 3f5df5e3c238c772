"""The learning side of one run, shared by the in-process trainer and the learner node: the TrainingCore
and everything a run keeps around it. Transport (DDS or a direct call) stays with the caller.

A RunSession owns
- demonstration set-up, with the task and dimension checks of `dac_ros.run.demos.load_demonstrations`;
- resume from its checkpoint, and the one rule for when a checkpoint is due;
- the results CSV (the evaluation protocol of Section 5.1), one row per evaluation step of the run, and done
  detection;
- the learner's statistics CSV (`train_stats`, dac_ros/run/train_stats.py);
- the update budget: K per transition in lockstep, capped by `replay_ratio` when free-running;
- the run's phases (compile, demonstrations, support estimate, warm-up, training: `dac_ros.run.phases`) and
  progress (steps/s, updates/s, last evaluation, time left over the phases ahead) with its observers
  (`dac_ros.run.hooks.RunHooks`).
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Iterable
from pathlib import Path

import torch

from dac_ros.config import RunConfig, config_for, task_spec
from dac_ros.envs import EnvSpec
from dac_ros.machine import mkl_hint
from dac_ros.run.checkpoint import checkpoint_exists
from dac_ros.run.core import CoreReport, TrainingCore
from dac_ros.run.demos import load_demonstrations
from dac_ros.run.evaluation import (
    EpisodeRecord,
    EvaluationRecord,
    append_csv,
    current_commit,
    drop_rows_after,
    evaluation_due,
    machine_label,
    read_run_rows,
    restore_rows,
)
from dac_ros.run.hooks import RunHooks
from dac_ros.run.phases import (
    EXPLAINED,
    LABELS,
    PHASES,
    Phases,
    Timings,
    duration,
    left_text,
    timing_key,
    use_compile_cache,
)
from dac_ros.run.train_stats import TrainStats
from dac_ros.types import Demonstrations, Transition


class ResultsConflict(ValueError):
    """The results CSV already holds a different row for an evaluation step of this run (task, algorithm,
    seed): the step is not written twice."""


class RunSession:
    def __init__(
        self,
        run: RunConfig,
        spec: EnvSpec,
        checkpoint_path: str | Path | None = None,
        hooks: Iterable[RunHooks] = (),
        log: Callable[[str], None] | None = None,
        algo=None,
    ):
        """`algo`: an algorithm for the core to drive instead of a new one (TrainingCore)."""
        # first: building the algorithm imports inductor, which fixes TORCHINDUCTOR_CACHE_DIR to torch's default
        self.cache = use_compile_cache()
        task_spec(run.task)
        if spec.task and spec.task != run.task:
            raise ValueError(f"environment spec is for {spec.task!r}, the run is {run.task!r}")
        self.run, self.spec = run, spec
        self.algo_cfg = config_for(run.algorithm, run.task, run.algo)
        self.core = TrainingCore(
            spec,
            run.algorithm,
            seed=run.seed,
            algo_config=self.algo_cfg,
            weights_interval=run.weights_interval,
            algo=algo,
        )
        self.checkpoint_path = Path(checkpoint_path) if checkpoint_path else None
        self.hooks: list[RunHooks] = list(hooks)
        self.log = log or (lambda message: print(message, flush=True))
        self.commit = current_commit()
        self.machine = machine_label()
        self.precision = str(getattr(config_for(run.algorithm, run.task, run.algo), "precision", ""))
        self.evaluations: list[EvaluationRecord] = []
        self.evaluated_steps: set[int] = set()
        self._held: dict[int, EvaluationRecord] | None = None  # this run's rows in the results CSV, read lazily
        self.doubled: list[int] = []
        """Steps the results CSV held twice for this run when read (a file an earlier writer doubled)."""
        self.conflicts: list[int] = []
        """Steps refused because the results CSV holds a different row for them (ResultsConflict)."""
        self.deduplicated: list[int] = []
        """Steps the results CSV already held identically (a re-sent evaluation after a restart): not written."""
        self.train_stats = (
            TrainStats(run.train_stats, run.task, run.algorithm, run.seed, run.train_stats_interval, self.commit)
            if run.train_stats
            else None
        )
        self.last_checkpoint_step = 0
        self.past_budget = 0
        """Transitions offered past the step budget (consume): not trained on."""
        self.started = time.monotonic()
        self._rate_mark = (self.started, 0, 0)  # (time, env_steps, update_steps) of the last progress sample
        self._rates = (0.0, 0.0)
        self.timings = Timings(
            timing_key(run.task, run.algorithm, dataclasses.asdict(self.algo_cfg), torch.get_num_threads())
        )
        self.phases = Phases(self.timings)
        self._phase_step = 0  # env_steps when the warm-up or training phase began
        self._progress_told = self.started  # when on_progress last ran
        self._explained = False  # the time left's basis said (once, at the first phase)
        self._compile_pending = bool(getattr(self.algo_cfg, "compile", False)) and hasattr(self.core.algo, "warm_up")
        self._hinted = False  # mkl_hint said (once)

    # ---- compile at start-up -------------------------------------------------------------------------------
    def warm_up(self) -> None:
        """compile=true: compile the update now, before the run's first transition (Algorithm.warm_up: on
        synthetic data, every piece of state left as it was). A seed of an ensemble has none of its own: the
        ensemble compiles once for all its seeds."""
        algo = self.core.algo
        hint = mkl_hint(getattr(self.algo_cfg, "precision", "fp32"))
        if hint and not self._hinted:
            self._hinted = True
            self.log(hint)
        if not self._compile_pending:
            return
        self.log(
            f"compiling the {self.run.algorithm} update before the run starts (compile=true; eager: "
            f"compile:=false or --no-compile); compiled graphs are cached in {self.cache}"
        )
        if self.timings.rate("compile") is None and self.timings.rate("compile_cold") is None:
            # the first compile of this config here fills the cache: its time is no estimate for the next ones
            self.phases.record_as["compile"] = "compile_cold"
        self.enter_phase("compile", detail=f"the {self.run.algorithm} update (cache {self.cache})")
        t0 = time.monotonic()
        algo.warm_up()
        self._compile_pending = False
        self.phases.advance(1, f"the {self.run.algorithm} update compiled in {time.monotonic() - t0:.1f} s")
        self.tell_phase()

    # ---- resume ----------------------------------------------------------------------------------------
    @property
    def has_checkpoint(self) -> bool:
        return self.checkpoint_path is not None and checkpoint_exists(self.checkpoint_path)

    def resume(self) -> tuple[dict[str, torch.Tensor], dict] | None:
        """Restore from the checkpoint when there is one: the core (D_E and DAC's fitted support estimate
        included), the evaluations so far, and the results CSV cut back to them (rows a killed predecessor
        wrote after the checkpoint are written anew). Returns the caller's own (tensors, extra state), or
        None for a fresh run."""
        path = self.checkpoint_path
        if path is None or not checkpoint_exists(path):
            return None
        tensors, extra = self.core.load(path)
        self.evaluations = [EvaluationRecord.from_row(r) for r in extra.get("evaluations", [])]
        self.evaluated_steps = {int(s) for s in extra.get("evaluated", [])} | {e.env_step for e in self.evaluations}
        self.last_checkpoint_step = self.core.env_steps
        self._rate_mark = (time.monotonic(), self.core.env_steps, self.core.update_steps)
        run = self.run
        if run.results:
            last = max(self.evaluated_steps, default=0)
            dropped = drop_rows_after(run.results, run.task, run.algorithm, run.seed, last)
            if dropped:
                self.log(
                    f"{run.results}: dropped {dropped} row(s) past step {last}, written after the checkpoint "
                    "this run resumes from"
                )
            restored = restore_rows(run.results, self.evaluations)
            if restored:
                self.log(f"{run.results}: wrote back {restored} row(s) of the checkpoint that the file lacked")
            self._held = None
        if self.train_stats is not None:
            drop_rows_after(run.train_stats, run.task, run.algorithm, run.seed, self.core.env_steps)
            self.train_stats.restart()
        core = self.core
        self.log(
            f"resumed from {self.checkpoint_path}: {core.env_steps} transitions, {core.update_steps} updates, "
            f"policy v{core.policy_version}"
        )
        return tensors, extra

    # ---- demonstrations --------------------------------------------------------------------------------
    @property
    def ready(self) -> bool:
        """Demonstrations set, or not needed: transitions may be trained on."""
        return not self.core.needs_demonstrations

    def demonstrations_file(self) -> Demonstrations | None:
        """D_E read from `run.demos` (checked against the task's name and dims), or None: no file, or the
        checkpoint brought the set."""
        run = self.run
        if not run.demos or self.core.demo_size:
            return None
        self.enter_phase("demonstrations", detail=f"reading {run.demos}")
        return load_demonstrations(
            run.demos, self.spec.obs_dim, self.spec.act_dim, run.demo_trajectories, task=run.task
        )

    def receiving_demonstrations(self, received: int, source: str) -> None:
        """The demonstration phase while D_E arrives on a stream (`received` transitions so far)."""
        detail = f"{received:,} transitions received on {source}"
        if not self.enter_phase("demonstrations", detail=detail) and detail != self.phases.detail:
            self.phases.advance(0, detail)
            self.tell_phase()

    def load_demonstrations(self) -> bool:
        """Set D_E from `run.demos` (demonstrations_file). True when the session is ready; False when the
        algorithm still waits for demonstrations."""
        demos = self.demonstrations_file()
        if demos is not None:
            self.set_demonstrations(demos, self.run.demos)
        return self.ready

    def set_demonstrations(self, demos: Demonstrations, source: str) -> dict[str, float]:
        """Give the core D_E (DAC: the support estimate is fitted, its epochs reported as the support phase)."""
        t0 = time.monotonic()
        self.enter_phase("demonstrations", detail="")
        self.phases.advance(1, f"{len(demos):,} transitions, {demos.n_trajectories} trajectories loaded from {source}")
        self.tell_phase()
        epochs = self.support_epochs()
        on_epoch = None
        if epochs:
            self.enter_phase("support", total=epochs, detail=f"epoch 0/{epochs}")

            def on_epoch(k: int, total: int, loss: float) -> None:
                self.phases.advance(k, f"epoch {k}/{total}, loss {loss:.4g}")
                self.tell_phase()

        stats = self.core.set_demonstrations(demos, on_epoch)
        summary = ", ".join(f"{k} {v:.4g}" for k, v in stats.items())
        self.log(
            f"demonstrations set from {source}: {len(demos)} transitions, {demos.n_trajectories} trajectories "
            f"({time.monotonic() - t0:.1f} s{'; ' + summary if summary else ''})"
        )
        for h in self.hooks:
            h.on_demonstrations(self.core.update_steps, self.core.env_steps, stats)
        return stats

    def start(self) -> None:
        """Announce the set-up session to the hooks (once the demonstrations are set, when there are any); the
        warm-up or training phase begins."""
        for h in self.hooks:
            h.on_start(self.run, self.algo_cfg, dict(self.core.demo_stats))
        self.step_phase()

    def support_epochs(self) -> int:
        """Epochs of the support estimate's fit (Eq. 14) when D_E is set; 0 for an algorithm without one."""
        return int(getattr(self.algo_cfg, "rnd_epochs", 0) or 0) if self.core.algo.uses_demonstrations else 0

    # ---- phases ----------------------------------------------------------------------------------------
    def enter_phase(self, name: str, total: float = 1.0, detail: str = "") -> bool:
        """Begin phase `name` and tell the hooks; False (nothing told) when it is the current one."""
        if not self.phases.enter(name, total, detail):
            return False
        if not self._explained:
            self._explained = True
            known = "" if self.timings.rates else "; none yet for this config"
            self.log(f"{EXPLAINED} ({self.timings.path}{known})")
        self.tell_phase()
        return True

    def tell_phase(self) -> None:
        p = self.progress()
        for h in self.hooks:
            h.on_phase(p)

    def step_phase(self) -> None:
        """After a transition: the warm-up's or training's count, and the change from one to the other."""
        steps, warmup = self.core.env_steps, self.core.cfg.warmup_steps
        name = "warmup" if steps < warmup else "training"
        if name != self.phases.name:
            total = warmup - steps if name == "warmup" else self.run.total_steps - max(steps, warmup)
            self._phase_step = steps
            self.enter_phase(name, total=max(total, 0))
        else:
            self.phases.done = steps - self._phase_step
        now = time.monotonic()
        if now - self._progress_told >= 1.0:
            self._progress_told = now
            p = self.progress()
            for h in self.hooks:
                h.on_progress(p)

    def ahead(self) -> list[tuple[str, float, float]]:
        """The phases after the current one, as (phase, units, 1.0) for `Phases.left`."""
        core, cfg, run = self.core, self.core.cfg, self.run
        at = PHASES.index(self.phases.name) if self.phases.name in PHASES else -1
        steps = core.env_steps
        units = {
            "compile": 1.0 if self._compile_pending else 0.0,
            "demonstrations": 1.0 if core.needs_demonstrations else 0.0,
            "support": float(self.support_epochs()) if core.needs_demonstrations else 0.0,
            "warmup": float(max(cfg.warmup_steps - steps, 0)),
            "training": float(max(run.total_steps - max(steps, cfg.warmup_steps), 0)),
        }
        return [(name, units[name], 1.0) for name in PHASES[at + 1 :] if units[name] > 0]

    # ---- transitions and updates -----------------------------------------------------------------------
    def consume(self, t: Transition, lockstep: bool = True) -> CoreReport:
        """One accepted transition. Lockstep: stored, then the K updates it makes due; free-running: stored
        only (the caller runs `update_budget()` updates as time allows). Past the step budget (total_steps, from
        every actor of a fleet together) it is neither stored nor trained on: `past_budget` in the report (the
        one place the budget is judged; a lockstep learner still acks it, which tells its sim the budget is
        reached)."""
        if self.core.env_steps >= self.run.total_steps:
            self.past_budget += 1
            return CoreReport(past_budget=True)
        if not lockstep:
            self.core.observe(t)
            self.step_phase()
            return CoreReport()
        report = self.core.add_transition(t)
        self.report(report)
        self.step_phase()
        return report

    def update_budget(self, replay_ratio: float = 0.0) -> int:
        """Free-running: updates that may run now, as due by the algorithm, at most `replay_ratio` (0: K)
        per transition after warm-up."""
        core, cfg = self.core, self.core.cfg
        if core.algo.updates_due(core.env_steps) <= 0:
            return 0
        ratio = replay_ratio or cfg.updates_per_step
        allowed = int(ratio * (core.env_steps - cfg.warmup_steps + 1))
        return max(0, allowed - core.update_steps)

    def update(self, n: int) -> CoreReport:
        report = self.core.update(n)
        self.report(report)
        return report

    def report(self, report: CoreReport) -> None:
        """Record the statistics of a report's updates (train_stats) and tell the hooks what they did."""
        if report.stats is None:
            return
        core = self.core
        if self.train_stats is not None:
            self.train_stats.add(report.stats, core.env_steps, core.update_steps)
        for h in self.hooks:
            h.on_learner(core.update_steps, core.env_steps, report.stats, core.replay_size, core.policy_version)

    # ---- results ---------------------------------------------------------------------------------------
    def record_episode(self, record: EpisodeRecord) -> None:
        for h in self.hooks:
            h.on_episode(record)

    def held_rows(self) -> dict[int, EvaluationRecord]:
        """This run's rows (task, algorithm, seed) in the results CSV by step, as the file holds them."""
        if self._held is None:
            self._held = {}
            if self.run.results:
                run = self.run
                for r in read_run_rows(run.results, run.task, run.algorithm, run.seed):
                    if r.env_step in self._held and r.env_step not in self.doubled:
                        self.doubled.append(r.env_step)
                    self._held[r.env_step] = r
        return self._held

    def record_evaluation(self, record: EvaluationRecord) -> bool:
        """Append one evaluation to the results CSV and tell the hooks; False (nothing written) for a step
        already recorded, as a re-sent result is. The file holds each step of the run once: a step it already
        holds with the same result (an evaluation re-sent to a learner restarted without a checkpoint) is taken
        as recorded and not written again; with another result, ResultsConflict (nothing written; the step
        counts as recorded, in `conflicts`)."""
        step = record.env_step
        if step in self.evaluated_steps:
            return False
        record.commit = record.commit or self.commit
        record.machine = record.machine or self.machine
        record.precision = record.precision or self.precision
        held = self.held_rows().get(step) if self.run.results else None
        if held is not None and not same_result(held, record):
            self.evaluated_steps.add(step)
            self.conflicts.append(step)
            raise ResultsConflict(
                f"{self.run.results} already holds a different row for step {step} of {record.task} "
                f"{record.algorithm} seed {record.seed} (policy v{held.policy_version}, return "
                f"{held.mean_return:.2f}; this one v{record.policy_version}, {record.mean_return:.2f}); not written "
                "(a results file of an earlier run? give this run its own)"
            )
        self.evaluations.append(record)
        self.evaluated_steps.add(step)
        if held is not None:
            self.deduplicated.append(step)
            self.log(
                f"{self.run.results} already holds this evaluation at step {step} (the same result); not written again"
            )
        elif self.run.results:
            append_csv(self.run.results, record)
            self.held_rows()[step] = record
        for h in self.hooks:
            h.on_evaluation(record)
        return True

    def results_problems(self) -> str:
        """'' when the results CSV holds each evaluation step of this run once and no row was refused; else
        what is wrong, in one line."""
        problems = []
        if self.doubled:
            problems.append(f"{self.run.results} holds step(s) {', '.join(map(str, sorted(self.doubled)))} twice")
        if self.conflicts:
            problems.append(
                f"{len(self.conflicts)} evaluation(s) refused (step(s) "
                f"{', '.join(map(str, sorted(self.conflicts)))}): {self.run.results} holds other rows "
                "for them"
            )
        return "; ".join(problems)

    @property
    def finished(self) -> bool:
        """The step budget is consumed and, with evaluations, the final one (at total_steps) is recorded."""
        run = self.run
        if self.core.env_steps < run.total_steps:
            return False
        return run.eval_episodes <= 0 or max(self.evaluated_steps, default=-1) >= run.total_steps

    # ---- checkpoints -----------------------------------------------------------------------------------
    def checkpoint_due(self) -> bool:
        """Every `checkpoint_interval` environment steps, never right before an evaluation round (the sim
        checkpoints between training steps only, so both sides checkpoint at the same step)."""
        run, step = self.run, self.core.env_steps
        return (
            self.checkpoint_path is not None
            and step - self.last_checkpoint_step >= run.checkpoint_interval
            and not evaluation_due(step, run.total_steps, run.eval_interval, run.eval_episodes)
        )

    def checkpoint(
        self,
        extra_tensors: dict[str, torch.Tensor] | None = None,
        extra_state: dict | None = None,
        path: str | Path | None = None,
    ) -> None:
        """Save the core, the evaluations so far and the caller's own state (to `path` or checkpoint_path)."""
        target = Path(path) if path is not None else self.checkpoint_path
        if target is None:
            raise ValueError("this session has no checkpoint path")
        extra = {
            "evaluations": [e.row() for e in self.evaluations],
            "evaluated": sorted(self.evaluated_steps),
            "commit": self.commit,
            **(extra_state or {}),
        }
        self.core.save(target, extra_tensors, extra)
        if path is None or target == self.checkpoint_path:
            self.last_checkpoint_step = self.core.env_steps
        for h in self.hooks:
            h.on_checkpoint(str(target), self.core.env_steps)

    # ---- progress --------------------------------------------------------------------------------------
    def progress(self) -> dict[str, float]:
        """Steps, rates over the time since the previous call (at least 1 s), the last evaluation's mean
        return, the current phase and the time left over it and the phases ahead (`dac_ros.run.phases`:
        `left_unknown` names those without a measured rate, whose time is not in `seconds_left`)."""
        core, now = self.core, time.monotonic()
        t0, s0, u0 = self._rate_mark
        if now - t0 >= 1.0:
            self._rates = ((core.env_steps - s0) / (now - t0), (core.update_steps - u0) / (now - t0))
            self._rate_mark = (now, core.env_steps, core.update_steps)
        steps_s, updates_s = self._rates
        seconds_left, unknown = self.phases.left(self.ahead())
        last = self.evaluations[-1] if self.evaluations else None
        return {
            **self.phases.snapshot(),
            "env_step": core.env_steps,
            "total_steps": self.run.total_steps,
            "update_step": core.update_steps,
            "steps_per_s": steps_s,
            "updates_per_s": updates_s,
            "last_eval_step": last.env_step if last else -1,
            "last_eval_return": last.mean_return if last else float("nan"),
            "seconds_left": seconds_left,
            "left_unknown": ",".join(unknown),
            "elapsed": now - self.started,
        }

    def close(self) -> None:
        """The run ends here (normally or on a stop): the last window of train_stats is written (a resume drops
        it if it ends past the checkpoint), the hooks flush what they buffer."""
        if self.train_stats is not None:
            self.train_stats.flush()
        self.phases.finish()  # the last phase's rate kept for the next run's estimate
        for h in self.hooks:
            h.on_close()


def same_result(a: EvaluationRecord, b: EvaluationRecord) -> bool:
    """The same evaluation: run, step, policy version and every return (the commit may differ)."""
    return (a.task, a.algorithm, a.seed, a.env_step, a.policy_version) == (
        b.task,
        b.algorithm,
        b.seed,
        b.env_step,
        b.policy_version,
    ) and list(map(float, a.returns)) == list(map(float, b.returns))


def format_progress(p: dict, label: str = "") -> str:
    """One line for the current phase:
    `label compile: the dac update (cache ...) | 12s so far | ~3m left`,
    `label support estimate: epoch 12/200, loss 0.0312 | 40s so far | ~3m left`,
    `label warm-up step 1,200/7,000 | 440 steps/s | 0 upd/s | eval - | ~2m left`,
    `label step 12,000/100,000 | 85 steps/s | 84 upd/s | eval 1234.5 @10,000 | ~17m left`
    (a progress dict without a phase: the training line)."""
    phase = str(p.get("phase") or "training")
    left = left_text(float(p["seconds_left"]), p.get("left_unknown", ""))
    head = f"{label} " if label else ""
    if phase in ("compile", "demonstrations", "support"):
        elapsed = duration(float(p.get("phase_elapsed", 0.0)))
        return f"{head}{LABELS[phase]}: {p.get('phase_detail', '')} | {elapsed} so far | {left}"
    evaluation = (
        f"eval {p['last_eval_return']:.1f} @{int(p['last_eval_step']):,}" if p["last_eval_step"] >= 0 else "eval -"
    )
    step = "warm-up step" if phase == "warmup" else "step"
    return (
        f"{head}{step} {int(p['env_step']):,}/{int(p['total_steps']):,} | {p['steps_per_s']:.0f} steps/s | "
        f"{p['updates_per_s']:.0f} upd/s | {evaluation} | {left}"
    )
