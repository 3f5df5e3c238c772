"""The learner node's part of a distributed run around a RunSession, as plain logic on an injected clock (no
rclpy: tested without DDS in tests/test_learnerrun.py); the node only moves the messages it names
(`LearnerWire`).

A LearnerRun owns
- the demonstrations: from a file, or collected from the /dac/demonstrations stream until complete (the
  player's end marker, `demo_count`, or `demo_idle_timeout` s without a new one), then set on a thread of its
  own (DAC fits its support estimate on D_E, Eq. 14) while Status keeps flowing and transitions are queued;
- every received transition (alone, or each row of a free-running sim's batch): its content checked
  (`dac_ros.ros.checks.TransitionChecker`, a batch judged on whole columns), its seq judged by the delivery
  protocol's `dac_ros.link.Receiver` (per-actor seqs, go-back-N nacks, duplicates, gaps), then trained on,
  queued or rejected; the acks and the position for the sims;
- the update budget (lockstep: K per transition; free-running: slices of TRAIN_SLICE s of updates, at most
  `replay_ratio` per transition, the training timer paused while none are due);
- the evaluation rows (the results CSV of Section 5.1, each step once), the checkpoint's timing, the run-end
  rules, the `done` line and the exit code (1 when transitions are missing, the budget is not consumed or an
  evaluation row was refused), and what Status reports.
"""

from __future__ import annotations

import threading
from collections import deque
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Protocol

import numpy as np
import torch

from dac_ros.config import RunConfig
from dac_ros.envs import env_spec
from dac_ros.link import Ack, End, Receiver
from dac_ros.ros.checks import Counters, DemoCollector, TransitionChecker
from dac_ros.run.core import CoreReport, TrainingCore
from dac_ros.run.evaluation import EvaluationRecord
from dac_ros.run.hooks import RunHooks
from dac_ros.run.session import ResultsConflict, RunSession
from dac_ros.run.simloop import LEARNER_DEMOS_STATE
from dac_ros.types import Demonstrations, Transition
from dac_ros.weights import PolicyWeights

TRAIN_SLICE = 0.02
"""Free-running: seconds of updates per timer callback before incoming messages are served again."""
TICK_PERIOD = 0.5
"""Seconds between the learner's ticks (nacks again, positions, the run-end rules): its node's timer, and
free-running also `train_slice` once that much time has passed. rclpy's events executor can leave a 0.5 s timer
unserved for seconds while a 1 ms timer (train_slice) and a stream of messages keep it busy (2.5 s measured with
0.5 ms per message at 100 Hz: benchmarks/diagnostics/diagnose_executor_tick.py); a nack repeated that late let
a re-send wait run out (docs/ros.md)."""
DEMONSTRATIONS = "/dac/demonstrations"
"""The demonstration stream's topic (dac_ros.ros.topics.DEMONSTRATIONS), named in the learner's lines."""
DEMOS_DONE_STATE = "done"
"""Status.state of the demonstration end marker (dac_ros.ros.topics.DEMOS_DONE_STATE)."""
BATCH_SENDERS_EVERY = 0.5
"""Free-running: seconds between counts of the publishers of transition batches (see `takes_singles`)."""
WAITING_EVERY = 10.0
"""Seconds between the lines of a learner still waiting for its demonstrations."""


def learner_session(
    run: RunConfig, hooks: Iterable[RunHooks] = (), log: Callable[[str], None] | None = None
) -> RunSession:
    """The learner's RunSession: its checkpoint in `checkpoint_dir/learner` (none without a checkpoint_dir)."""
    checkpoint_path = Path(run.checkpoint_dir) / "learner" if run.checkpoint_dir else None
    return RunSession(run, env_spec(run.task), checkpoint_path=checkpoint_path, hooks=hooks, log=log)


class Columns(Protocol):
    """A received TransitionBatch as columns (dac_ros.ros.convert.BatchColumns): `n` rows, `strings[name]`,
    `cols[name]` of shape (n,) or (n, width), `ragged` the columns whose length fits no row count."""

    @property
    def n(self) -> int: ...

    @property
    def strings(self) -> dict[str, str]: ...

    @property
    def cols(self) -> dict[str, np.ndarray]: ...

    @property
    def ragged(self) -> list[str]: ...

    def rows(self) -> list[Transition]:
        """The transitions, in order."""
        ...


class LearnerWire(Protocol):
    """What a LearnerRun asks of its transport (the learner node publishes and logs; a test records)."""

    def publish_ack(self, ack: Ack, durable_eval: int) -> None:
        """A TrainerAck: `ack` with the learner's counts (its core's, now) and `durable_eval`, the latest
        evaluation step the sims may forget."""
        ...

    def publish_weights(self, weights: PolicyWeights) -> None: ...

    def set_state(self, state: str) -> None: ...

    def info(self, line: str) -> None: ...

    def warning(self, line: str) -> None: ...

    def error(self, line: str) -> None: ...

    def log_rejection(self, kind: str, reason: str) -> None:
        """A rejection, already counted in the counters: log it (rate-limited per kind)."""
        ...

    def batch_senders(self) -> int:
        """Publishers of transition batches (free-running sims) now matched."""
        ...

    def subscribe_demonstrations(self) -> None:
        """Hand each transition of the demonstration stream to `demonstration`, and call `check_demonstrations`
        every 0.1 s."""
        ...

    def watch_fit(self, on: bool) -> None:
        """Call `check_fit` every 50 ms (on) or no longer (the demonstration thread is done)."""
        ...

    def train(self, on: bool) -> None:
        """Free-running: call `train_slice` every 1 ms (on), or pause that timer (no updates are due)."""
        ...

    def fatal(self, message: str, exit_code: int = 2) -> None:
        """The run cannot go on: log `message` as FATAL, state `error`, and exit with `exit_code`."""
        ...

    def finish(self, exit_code: int = 0) -> None:
        """The run is over: deliver what is published, then exit with `exit_code`."""
        ...


class LearnerRun:
    """The learner's part of a run over the link: the demonstrations, every received transition's verdict and
    ack, the updates, the evaluation rows, the checkpoints and the run's end. `counters`: the Status counters
    (the node's), counted here. `replay_ratio` may change while the run goes (a runtime parameter)."""

    def __init__(
        self,
        session: RunSession,
        wire: LearnerWire,
        now: Callable[[], float],
        *,
        lockstep: bool,
        counters: Counters | None = None,
        replay_ratio: float = 0.0,
        demo_count: int = 0,
        demo_idle_timeout: float = 5.0,
        demo_marker_node: str = "bag_player",
        exit_on_done: bool = True,
    ):
        self.session, self.wire, self.now, self.lockstep = session, wire, now, lockstep
        self.counters = counters if counters is not None else Counters()
        self.replay_ratio, self.exit_on_done = replay_ratio, exit_on_done
        self.demo_count, self.demo_idle_timeout, self.demo_marker_node = demo_count, demo_idle_timeout, demo_marker_node
        run, spec = session.run, session.spec
        self.task, self.total_steps = run.task, run.total_steps
        self.checker = TransitionChecker(run.task, spec.obs_dim, spec.act_dim, counters=self.counters)
        self.state = "starting"
        self.exit_code: int | None = None
        """Set when the run ends (0, or 1: incomplete); None before."""
        self.durable_eval = -1  # latest evaluation step in the latest checkpoint
        self.fit: threading.Thread | None = None  # the demonstration set-up (DAC: the RND fit), off the executor
        self.fit_error: BaseException | None = None
        self.collector: DemoCollector | None = None
        self.wrong_demos: tuple[str, float] | None = None  # (task, when) of demonstrations of another task
        self.queue: deque[Transition] = deque()  # accepted, waiting for the demonstrations
        self.batch_senders = (0, -1.0)  # (publishers of batches, when counted): free-running, see takes_singles
        self.training = not lockstep  # free-running: the timer of train_slice is armed
        self.closed = False
        self.started = self.waiting_logged = self.ticked_at = now()
        resumed = session.resume()
        position = None  # no checkpoint: every actor starts at seq 0 (its sim keeps its log and re-sends)
        if resumed is not None:
            position = resumed[1].get("consumed", {})  # accepted but queued ones were not saved
            self.durable_eval = max(session.evaluated_steps, default=-1)
        self.receiver = Receiver(lockstep, now, session.checkpoint_path is not None, position)

    @property
    def core(self) -> TrainingCore:
        return self.session.core

    # ---- state and Status -----------------------------------------------------------------------------
    @property
    def ready(self) -> bool:
        """Demonstrations set (or not needed): transitions may be consumed."""
        return self.fit is None and self.session.ready

    def train_state(self) -> str:
        if not self.ready:
            return LEARNER_DEMOS_STATE
        return "warmup" if self.core.update_steps == 0 else "training"

    def _set_state(self, state: str) -> None:
        self.state = state
        self.wire.set_state(state)

    def status_values(self) -> dict[str, int]:
        """The learner's figures in its Status (while it collects demonstrations: those received so far)."""
        core = self.core
        demo_size = core.demo_size if self.collector is None or self.ready else len(self.collector.transitions)
        return {
            "env_step": core.env_steps,
            "update_step": core.update_steps,
            "policy_version": core.policy_version,
            "replay_size": core.replay_size,
            "demo_size": demo_size,
        }

    def reject(self, kind: str, reason: str) -> None:
        """Count a rejection of `kind` in Status and log it."""
        self.counters.reject(kind, reason)
        self.wire.log_rejection(kind, reason)

    def fatal(self, message: str, exit_code: int) -> None:
        self.state = "error"
        self.exit_code = exit_code
        self.wire.fatal(message, exit_code)

    # ---- start ----------------------------------------------------------------------------------------
    def begin(self) -> None:
        """The demonstrations: set from the file on their thread (`check_fit` goes on once they are in), or, when
        the algorithm needs them and neither the file nor the checkpoint brought them, collected from the
        stream (the wire subscribes to it)."""
        demos = self.session.demonstrations_file()
        if demos is not None:
            self.start_fit(demos, self.session.run.demos)
        elif not self.session.ready:
            run, spec = self.session.run, self.session.spec
            demo_checker = TransitionChecker(run.task, spec.obs_dim, spec.act_dim, "demonstration", self.counters)
            self.collector = DemoCollector(demo_checker, self.demo_count, self.demo_idle_timeout)
            self.wire.subscribe_demonstrations()
            self.wire.info(f"waiting for demonstrations on {DEMONSTRATIONS}")

    def start(self) -> None:
        """The run begins (once the node's readers are up): the first weights go out, the state is told."""
        if self.ready:
            self.session.start()
        self.wire.publish_weights(self.core.weights())
        self._set_state(self.train_state())
        self.wire.info(
            f"{'lockstep' if self.lockstep else 'free'} mode; policy v{self.core.policy_version} published; "
            f"{self.core.env_steps} transitions consumed so far"
        )

    # ---- demonstrations -------------------------------------------------------------------------------
    def demonstration(self, t: Transition) -> None:
        """One transition of the demonstration stream."""
        if self.ready:
            self.counters.received += 1
            return self.reject(
                "duplicate",
                f"demonstration seq {t.seq} from {t.actor_id!r}: the demonstration "
                f"set is already complete ({self.core.demo_size} transitions)",
            )
        if self.collector is None:
            return
        now = self.now()
        verdict = self.collector.add(t, now)
        if not verdict.ok:
            self.wire.log_rejection(verdict.kind, verdict.reason)
            if verdict.kind == "task" and t.task != self.task:
                self.wrong_demos = (t.task, now)
        elif verdict.gap:
            self.wire.warning(verdict.reason)

    def check_demonstrations(self) -> None:
        """Every 0.1 s while collecting: once the stream's set is complete, set it (or stop the run when the
        stream brought only another task's)."""
        if self.fit is not None:
            return  # check_fit goes on once the set-up is done
        if self.ready or self.collector is None:
            return
        now, c = self.now(), self.collector
        if (
            self.wrong_demos is not None
            and not c.transitions
            and (c.expected is not None or now - self.wrong_demos[1] > max(c.idle_timeout, 1.0))
        ):
            # the stream is over (end marker, or idle) and brought only another task's: as from a file
            return self.fatal(f"{DEMONSTRATIONS}: demonstrations of {self.wrong_demos[0]!r}, expected {self.task!r}", 2)
        if not c.complete(now):
            return
        try:
            demos = c.demonstrations(self.session.run.demo_trajectories)
        except ValueError as e:
            self.reject("other", f"demonstration stream unusable: {e}; waiting for more")
            c.done_reason = ""
            return
        self.start_fit(demos, f"{DEMONSTRATIONS} ({c.done_reason})")

    def start_fit(self, demos: Demonstrations, source: str) -> None:
        """Set D_E on a thread of its own (DAC fits its support estimate, Eq. 14), so Status keeps flowing and
        transitions are queued meanwhile; check_fit() goes on once it is done."""
        threads = torch.get_num_threads()

        def work() -> None:
            torch.set_num_threads(threads)  # the thread count of the node (float summation order)
            try:
                self.session.set_demonstrations(demos, source)
            except BaseException as e:  # reported on the caller's thread, by check_fit
                self.fit_error = e

        self.wire.info(f"setting {len(demos)} demonstration transitions from {source}")
        self.fit = threading.Thread(target=work, name="demonstrations", daemon=True)
        self.fit.start()
        self.wire.watch_fit(True)

    def check_fit(self) -> None:
        """Every 50 ms while the demonstrations are set: once done, training starts on the queued transitions,
        in order (a failed set-up ends the run with exit code 1)."""
        if self.fit is None or self.fit.is_alive():
            return
        self.fit.join()
        self.fit = None
        self.wire.watch_fit(False)
        if self.fit_error is not None:
            return self.fatal(f"setting the demonstrations failed: {self.fit_error!r}", 1)
        self.session.start()
        self._set_state(self.train_state())
        while self.queue:
            self.consume(self.queue.popleft())

    # ---- transitions ----------------------------------------------------------------------------------
    def takes_singles(self) -> bool:
        """Whether a Transition published alone is taken: lockstep, or free-running while no sim publishes
        batches (those carry the same transitions; a free-running sim's single copy is for a recorder).
        Publishers of batches are counted at most every BATCH_SENDERS_EVERY s."""
        if self.lockstep:
            return True
        n, when = self.batch_senders
        now = self.now()
        if now - when > BATCH_SENDERS_EVERY:
            n = self.wire.batch_senders()
            self.batch_senders = (n, now)
        return n == 0

    def transition(self, t: Transition) -> None:
        """One Transition that came alone (the node asks `takes_singles` before converting it)."""
        self.take(t, self.checker.validate(t))

    def batch(self, b: Columns) -> None:
        """The transitions of a batch, each as if it came alone (its seq judged by the receiver), validated
        column by column."""
        rows = b.rows()
        if self.batch_valid(b):
            for t in rows:
                self.take(t, None)
        else:  # which rows, and why, one by one
            for t in rows:
                self.take(t, self.checker.validate(t) or batch_problem(b))

    def batch_valid(self, b: Columns) -> bool:
        """Every row of `b` passes the checker (task, dims, finite values), judged on whole columns."""
        c = self.checker
        dims = {"obs": c.obs_dim, "action": c.act_dim, "next_obs": c.obs_dim}
        if b.ragged or b.strings.get("task") != c.task:
            return False
        if any(b.cols[name].shape[1] != dim for name, dim in dims.items()):
            return False
        return all(bool(np.isfinite(b.cols[name]).all()) for name in (*dims, "reward", "true_reward"))

    def take(self, t: Transition, problem: tuple[str, str] | None) -> None:
        """One received transition (`problem`: what is wrong with its content): the receiver's verdict, then
        trained on, queued or rejected."""
        receipt = self.receiver.receive(t.actor_id, t.seq, problem)
        for a in receipt.acks:
            self.send_ack(a)
        if receipt.note:
            (self.wire.warning if receipt.warning else self.wire.info)(receipt.note)
        c = self.counters
        c.received += 1
        if receipt.verdict == "drop":
            return  # go-back-N: the sim re-sends from the seq asked for
        if not receipt.ok:
            return self.reject(receipt.kind, f"{self.checker.where(t)}: {receipt.reason}")
        c.accepted, c.last_seq, c.gaps = c.accepted + 1, t.seq, c.gaps + receipt.gap
        if receipt.gap:
            self.wire.warning(f"{self.checker.where(t)}: {receipt.reason}")
        if not self.ready:
            self.queue.append(t)
            return
        self.consume(t)

    def consume(self, t: Transition) -> None:
        """Train on one accepted transition (lockstep: its K updates, then the ack). Past the step budget
        (RunSession.consume judges it) a transition is not trained on; lockstep acks it with the count, which
        tells its sim that the budget is reached."""
        report = self.session.consume(t, self.lockstep)
        if report.past_budget:
            if self.receiver.past_budget() == 1:
                self.wire.info(
                    f"step budget reached ({self.core.env_steps} transitions); later ones (first: "
                    f"seq {t.seq} from {t.actor_id!r}) are not trained on"
                )
            if self.lockstep:
                self.send_ack(self.receiver.ack(t.actor_id, t.seq))
            return
        ack_due = self.receiver.consumed_one(t.actor_id, t.seq, self.core.env_steps, self.total_steps)
        self.maybe_checkpoint()  # before the ack, which then tells the sim it may forget the transition
        if ack_due:  # lockstep first: the sim asks for the next action while the weights travel (the actor waits)
            self.send_ack(self.receiver.ack(t.actor_id, t.seq))
        if self.lockstep:
            self.report(report)
        elif not self.training and self.session.update_budget(self.replay_ratio) > 0:
            self.training = True  # updates are due again
            self.wire.train(True)
        self.check_done()

    def ack_policy_version(self) -> int:
        """The policy version an ack carries. Lockstep: the one the actor must use for the next step.
        Free-running: the current one once no update is due (every one the transitions so far allow has run),
        else 0; a free-running sim holds its final evaluation until an ack with every transition consumed names a
        version (docs/ros.md, "The final evaluation"), so that it measures the policy of the whole budget of
        updates and not how far a loaded machine got in real time."""
        if self.lockstep or self.session.update_budget(self.replay_ratio) <= 0:
            return self.core.policy_version
        return 0

    def send_ack(self, a: Ack) -> None:
        """Publish a receiver's ack with the evaluations the sim may forget (those in the latest checkpoint;
        without checkpoints, those recorded)."""
        durable_eval = (
            self.durable_eval
            if self.session.checkpoint_path is not None
            else max(self.session.evaluated_steps, default=-1)
        )
        self.wire.publish_ack(a, durable_eval)

    def report(self, report: CoreReport) -> None:
        if report.weights is not None:
            self.wire.publish_weights(report.weights)
        if report.updates and self.state == "warmup":
            self._set_state("training")

    def train_slice(self) -> None:
        """Free-running: updates as fast as possible for TRAIN_SLICE s, at most replay_ratio per transition after
        warm-up; the timer pauses once none are due (consume() re-arms it), so there are no idle calls."""
        if not self.ready or self.state == "done":  # done: the final checkpoint holds every update made
            return
        ratio = self.replay_ratio
        deadline = self.now() + TRAIN_SLICE
        while self.now() < deadline and self.session.update_budget(ratio) > 0:
            self.report(self.session.update(1))
        if self.now() - self.ticked_at >= TICK_PERIOD:
            self.tick()  # the node's timer may be starved meanwhile (TICK_PERIOD)
        if self.session.finished:
            self.check_done()
        if self.state != "done" and self.training and self.session.update_budget(ratio) <= 0:
            self.training = False
            self.wire.train(False)

    def tick(self) -> None:
        """Every TICK_PERIOD s: report a wait for demonstrations; nacks again and (free-running) the position;
        the run-end rules."""
        self.ticked_at = self.now()
        if not self.ready and self.fit is None and self.collector is not None:
            self.session.receiving_demonstrations(len(self.collector.transitions), DEMONSTRATIONS)
            if self.now() - self.waiting_logged > WAITING_EVERY:
                self.waiting_logged = self.now()
                self.wire.info(
                    f"still waiting for demonstrations: {len(self.collector.transitions)} received, "
                    f"{len(self.queue)} transitions queued"
                )
        for a in self.receiver.tick(done=self.state == "done"):
            self.send_ack(a)
        self.check_done(tick=True)

    # ---- results, end of run --------------------------------------------------------------------------
    def evaluation(self, record: EvaluationRecord) -> None:
        """An evaluation row from the evaluating sim: recorded once per step (a re-sent one is not), refused for
        another task or when the results CSV holds a different row for its step."""
        if record.task != self.task:
            self.counters.received += 1
            return self.reject("task", f"evaluation at step {record.env_step} for task {record.task!r}")
        try:
            if not self.session.record_evaluation(record):
                return  # a re-sent result
        except ResultsConflict as e:
            self.wire.error(str(e))
            return self.check_done()
        self.wire.info(
            f"evaluation at step {record.env_step} (policy v{record.policy_version}): "
            f"{record.mean_return:.1f} +- {record.std_return:.1f}"
        )
        self.check_done()

    def peer_status(self, node: str, state: str, demo_size: int, env_step: int) -> None:
        """Another node's Status: the demonstration end marker (`demo_marker_node`'s `done`), or a sim done
        with the whole budget taken (the grace of the run's end starts)."""
        if node == self.demo_marker_node and state == DEMOS_DONE_STATE:
            if self.collector is not None and not self.ready and self.collector.expected is None:
                self.wire.info(f"end marker from {node}: {demo_size} demonstration transitions")
                self.collector.marker(demo_size, self.now())
            return
        if state == "done" and env_step >= self.total_steps:
            self.receiver.sims_done()

    def check_done(self, tick: bool = False) -> None:
        """Done once the step budget is consumed and, with evaluations, the final one (at total_steps) is in:
        the run's end, for one pair or a fleet, in both modes; or, short of that, some seconds after the sims'
        done (Receiver.end)."""
        if self.state in ("done", "error"):
            return
        finished = self.session.finished
        updates_left = finished and not self.lockstep and self.session.update_budget(self.replay_ratio) > 0
        end = self.receiver.end(finished, updates_left, tick)
        if end is not None:
            self.done(end)

    def done(self, end: End) -> None:
        """The run's end: a final checkpoint, the `done` line, and, when it lost something, one ERROR line and
        exit code 1 (else 0)."""
        if self.state == "done":
            return
        if self.session.checkpoint_path is not None:
            self.checkpoint()
        self.session.close()
        self.closed = True
        core, r, total = self.core, self.receiver, self.total_steps
        self._set_state("done")
        self.wire.info(
            f"done: {core.env_steps} transitions, {core.update_steps} updates, policy "
            f"v{core.policy_version} in {self.now() - self.started:.1f} s; "
            f"{self.counters.rejected} rejected, {self.counters.gaps} missing; consumed per actor: "
            f"{r.stats.per_actor(r.consumed)}; {r.stats.past_budget} past the budget"
        )
        if rate := r.stats.rate(core.env_steps):
            self.wire.info(rate)
        problems = [p for p in (r.losses(), self.session.results_problems()) if p]
        if not end.complete:
            lacking = (
                f"{core.env_steps} of {total} transitions consumed"
                if core.env_steps < total
                else f"the final evaluation (step {total}) did not arrive"
            )
            problems.insert(0, f"{end.reason}; {lacking}")
        if problems:
            self.wire.error(f"run incomplete, exiting with code 1: {'; '.join(problems)}")
        self.exit_code = 1 if problems else 0
        if self.exit_on_done:
            self.wire.finish(self.exit_code)

    # ---- checkpoint / resume --------------------------------------------------------------------------
    def maybe_checkpoint(self) -> None:
        if self.session.checkpoint_due():
            self.checkpoint()

    def checkpoint(self) -> None:
        """The core at its consumed position (transitions accepted but queued are not in it: the sims
        re-send them)."""
        self.session.checkpoint(extra_state=self.receiver.checkpointed())
        self.durable_eval = max(self.session.evaluated_steps, default=-1)

    def close(self) -> None:
        """On a stop (SIGINT/SIGTERM) before the end: a final checkpoint at the consumed position, then the
        results and Rerun flushed; a restart with the same parameters continues from there."""
        if self.closed:
            return
        self.closed = True
        if self.state not in ("done", "error") and self.session.checkpoint_path is not None and self.ready:
            self.checkpoint()
            self.wire.info(
                f"stopped: checkpoint at {self.core.env_steps} transitions, "
                f"{self.core.update_steps} updates in {self.session.checkpoint_path}"
            )
        self.session.close()


def batch_problem(b: Columns) -> tuple[str, str] | None:
    """A column whose length fits no row count (its rows are unknown)."""
    scalar = [name for name in b.ragged if b.cols[name].ndim == 1]
    return ("shape", f"batch column {scalar[0]} has no value per row ({b.n} rows)") if scalar else None
