"""The learner node: owns the TrainingCore (DAC or a baseline), validates every transition from
/dac/transitions (and, from free-running sims, each transition of the batches on /dac/transition_batches),
trains, and publishes versioned PolicyWeights on /dac/policy every W updates; in
lockstep mode a TrainerAck per transition once its K updates are done. Demonstrations come from a file
(`demos:=bag-or.npz`) or the /dac/demonstrations stream (complete on the player's end marker, on
`demo_count`, or after `demo_idle_timeout` s without a new one); DAC starts updating only once they are set.
Evaluation rows go to `results` (CSV, each step once), checkpoints to `checkpoint_dir`, resumed from there on
start and written on a stop (SIGINT/SIGTERM). The delivery protocol (per-actor seqs, go-back-N nacks, the
position for the sims, the run-end rules) is `dac_ros.link.Receiver`; this node moves its messages
(docs/ros.md, "Faults and restarts"). A fleet of sim/actor pairs feeds it on the shared topics; the run ends when
it consumed total_steps from all of them and recorded the final evaluation: it says `done`, and every sim and
actor ends (docs/ros.md, "A fleet"). A run that ends with transitions missing, short of its budget or with an
evaluation row refused exits with code 1 and says so in one line.

Usage (after `bash scripts/setup.sh && source scripts/env.sh`):
    ros2 run learner_node learner_node --ros-args -p task:=Hopper-v5 -p demos:=bags/hopper \
        -p results:=runs/hopper.csv -p checkpoint_dir:=runs/ckpt
"""

from __future__ import annotations

import json
import math
import sys
import threading
import time
from collections import deque
from pathlib import Path

import numpy as np
import torch
from dac_msgs.msg import EvaluationResult, PolicyWeights, Status, TrainerAck, Transition, TransitionBatch
from std_msgs.msg import String

from dac_ros.envs import env_spec
from dac_ros.link import Ack as AckData
from dac_ros.link import End, Receiver
from dac_ros.ros import topics
from dac_ros.ros.checks import DemoCollector, TransitionChecker
from dac_ros.ros.convert import (
    BatchColumns,
    ack_msg,
    msg_to_evaluation,
    msg_to_transition,
    status_msg,
    weights_to_msg,
)
from dac_ros.ros.node_main import DacNode
from dac_ros.ros.node_main import main as node_main
from dac_ros.run.core import CoreReport, TrainingCore
from dac_ros.run.hooks import RunHooks
from dac_ros.run.session import ResultsConflict, RunSession
from dac_ros.types import Transition as TransitionData

SETTINGS = [
    "mode",
    "run_id",
    "status_period",
    "exit_on_done",
    "threads",
    "replay_ratio",
    "demo_count",
    "demo_idle_timeout",
    "demo_marker_node",
]
TRAIN_SLICE = 0.02
"""Free-running: seconds of updates per timer callback before incoming messages are served again."""


class LearnerViz(RunHooks):
    """The learner's part of the run's Rerun recording (the sim and actor nodes log theirs)."""

    def __init__(self, viz):
        self.viz = viz

    def on_demonstrations(self, update_step: int, env_step: int, demo_stats: dict[str, float]) -> None:
        self.viz.log_support(update_step, None, demo_stats.get("rnd/support_on_demos"))

    def on_learner(self, update_step, env_step, stats, replay_size, policy_version) -> None:
        self.viz.log_learner(update_step, env_step, stats, replay_size=replay_size, policy_version=policy_version)


class LearnerProgress(RunHooks):
    """The learner's phases and progress on /dac/progress (the launcher's progress line): at each phase event
    (the compile, the demonstrations, each epoch of the support fit, the warm-up, training), from whichever
    thread runs it, and every status period (LearnerNode.publish_status)."""

    def __init__(self, node: LearnerNode):
        self.node = node

    def on_phase(self, progress: dict) -> None:
        self.node.publish_progress(progress)


class LearnerNode(DacNode):
    def __init__(self):
        super().__init__("learner", SETTINGS)
        p, run = self.params, self.params.run
        self.progress_pub = self.create_publisher(String, topics.PROGRESS, topics.PROGRESS_QOS)
        if p["threads"]:
            torch.set_num_threads(p["threads"])
        self.lockstep = p["mode"] == "lockstep"
        spec = env_spec(run.task)
        checkpoint_path = Path(run.checkpoint_dir) / "learner" if run.checkpoint_dir else None
        self.session = RunSession(
            run,
            spec,
            checkpoint_path=checkpoint_path,
            hooks=[LearnerViz(self.viz), LearnerProgress(self)],
            log=self.get_logger().info,
        )
        self.checker = TransitionChecker(run.task, spec.obs_dim, spec.act_dim, counters=self.counters)
        self.incarnation = time.time_ns() // 1_000_000
        self.durable_eval = -1  # latest evaluation step in the latest checkpoint
        self.fit: threading.Thread | None = None  # the demonstration set-up (DAC: the RND fit), off the executor
        self.fit_error: BaseException | None = None
        self.wrong_demos: tuple[str, float] | None = None  # (task, when) of demonstrations of another task
        self.queue: deque[TransitionData] = deque()  # accepted, waiting for the demonstrations
        self.closed = False
        self.waiting_logged = time.monotonic()
        self.started = time.monotonic()
        resumed = self.session.resume()
        position = None  # no checkpoint: every actor starts at seq 0 (its sim keeps its log and re-sends)
        if resumed is not None:
            position = resumed[1].get("consumed", {})  # accepted but queued ones were not saved
            self.durable_eval = max(self.session.evaluated_steps, default=-1)
        self.receiver = Receiver(self.lockstep, time.monotonic, checkpoint_path is not None, position)

        self.session.warm_up()  # compile=true: the compile now, before the executor spins (not at the first update)

        self.policy_pub = self.create_publisher(PolicyWeights, topics.POLICY, topics.POLICY_QOS)
        self.ack_pub = self.create_publisher(TrainerAck, topics.TRAINER_ACK, topics.ACK_QOS)

        self.collector: DemoCollector | None = None
        demos = self.session.demonstrations_file()
        if demos is not None:
            self.start_fit(demos, run.demos)
        elif not self.session.ready:
            demo_checker = TransitionChecker(
                run.task, spec.obs_dim, spec.act_dim, "demonstration", counters=self.counters
            )
            self.collector = DemoCollector(demo_checker, p["demo_count"], p["demo_idle_timeout"])
            self.create_subscription(
                Transition, topics.DEMONSTRATIONS, self.on_demonstration, topics.DEMONSTRATIONS_QOS
            )
            self.create_timer(0.1, self.check_demonstrations)
            self.get_logger().info(f"waiting for demonstrations on {topics.DEMONSTRATIONS}")

        self.create_subscription(Transition, topics.TRANSITIONS, self.on_transition, topics.TRANSITIONS_QOS)
        self.create_subscription(
            TransitionBatch, topics.TRANSITION_BATCHES, self.on_batch, topics.TRANSITION_BATCHES_QOS
        )
        self.batch_senders = (0, -1.0)  # (publishers of batches, when counted): free-running, see on_transition
        self.create_subscription(EvaluationResult, topics.EVALUATIONS, self.on_evaluation, topics.RESULTS_QOS)
        self.create_subscription(Status, topics.STATUS, self.on_status, topics.STATUS_SUB_QOS)
        self.train_timer = self.create_timer(0.001, self.train_slice) if not self.lockstep else None
        self.create_timer(0.5, self.on_tick)
        if self.ready:
            self.session.start()
        self.publish_weights(self.core.weights())
        self.set_state(self.train_state())
        self.get_logger().info(
            f"{p['mode']} mode; policy v{self.core.policy_version} published; "
            f"{self.core.env_steps} transitions consumed so far"
        )

    @property
    def core(self) -> TrainingCore:
        return self.session.core

    # ---- Status ---------------------------------------------------------------------------------------
    @property
    def ready(self) -> bool:
        """Demonstrations set (or not needed): transitions may be consumed."""
        return self.fit is None and self.session.ready

    def train_state(self) -> str:
        if not self.ready:
            return topics.LEARNER_DEMOS_STATE
        return "warmup" if self.core.update_steps == 0 else "training"

    def status(self) -> Status:
        core = self.core
        demo_size = core.demo_size if self.collector is None or self.ready else len(self.collector.transitions)
        return status_msg(
            self.get_name(),
            self.state,
            self.counters,
            env_step=core.env_steps,
            update_step=core.update_steps,
            policy_version=core.policy_version,
            replay_size=core.replay_size,
            demo_size=demo_size,
            run_id=self.run_id,
            incarnation=self.incarnation,
        )

    def publish_status(self) -> None:
        super().publish_status()
        if hasattr(self, "session"):
            self.publish_progress(self.session.progress())

    def publish_progress(self, progress: dict) -> None:
        """`progress` (RunSession.progress) as JSON on /dac/progress, with this node's name and state."""
        values = {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in progress.items()}
        values.update(node=self.get_name(), state=self.state, run_id=self.run_id)
        self.progress_pub.publish(String(data=json.dumps(values)))

    # ---- demonstrations -------------------------------------------------------------------------------
    def on_demonstration(self, msg: Transition) -> None:
        if self.ready:
            self.counters.received += 1
            return self.reject(
                "duplicate",
                f"demonstration seq {msg.seq} from {msg.actor_id!r}: the demonstration "
                f"set is already complete ({self.core.demo_size} transitions)",
            )
        if self.collector is None:  # (subscribed only with a collector)
            return
        t = msg_to_transition(msg)
        verdict = self.collector.add(t, time.monotonic())
        if not verdict.ok:
            self.log_rejection(verdict.kind, verdict.reason)
            if verdict.kind == "task" and t.task != self.params.run.task:
                self.wrong_demos = (t.task, time.monotonic())
        elif verdict.gap:
            self.get_logger().warning(verdict.reason)

    def check_demonstrations(self) -> None:
        if self.fit is not None:
            return  # check_fit's timer goes on once the set-up is done
        if self.ready or self.collector is None:
            return
        now, c = time.monotonic(), self.collector
        if (
            self.wrong_demos is not None
            and not c.transitions
            and (c.expected is not None or now - self.wrong_demos[1] > max(c.idle_timeout, 1.0))
        ):
            # the stream is over (end marker, or idle) and brought only another task's: as from a file
            return self.fatal(
                f"{topics.DEMONSTRATIONS}: demonstrations of {self.wrong_demos[0]!r}, expected {self.params.run.task!r}"
            )
        if not c.complete(now):
            return
        try:
            demos = self.collector.demonstrations(self.params.run.demo_trajectories)
        except ValueError as e:
            self.reject("other", f"demonstration stream unusable: {e}; waiting for more")
            self.collector.done_reason = ""
            return
        self.start_fit(demos, f"{topics.DEMONSTRATIONS} ({self.collector.done_reason})")

    def start_fit(self, demos, source: str) -> None:
        """Set D_E on a thread of its own (DAC fits its support estimate, Eq. 14), so Status keeps flowing and
        transitions are queued meanwhile; check_fit() goes on once it is done."""
        threads = torch.get_num_threads()

        def work() -> None:
            torch.set_num_threads(threads)  # the thread count of the node (float summation order)
            try:
                self.session.set_demonstrations(demos, source)
            except BaseException as e:  # reported on the executor thread
                self.fit_error = e

        self.get_logger().info(f"setting {len(demos)} demonstration transitions from {source}")
        self.fit = threading.Thread(target=work, name="demonstrations", daemon=True)
        self.fit.start()
        self._fit_timer = self.create_timer(0.05, self.check_fit)

    def check_fit(self) -> None:
        if self.fit is None or self.fit.is_alive():
            return
        self.fit.join()
        self.fit = None
        self.destroy_timer(self._fit_timer)
        if self.fit_error is not None:
            return self.fatal(f"setting the demonstrations failed: {self.fit_error!r}", 1)
        self.session.start()
        self.set_state(self.train_state())
        while self.queue:
            self.consume(self.queue.popleft())

    # ---- transitions ----------------------------------------------------------------------------------
    def on_transition(self, msg: Transition) -> None:
        if not self.lockstep and self.sims_batch():
            return  # a free-running sim's copy for a recorder: its batches carry the same transitions
        t = msg_to_transition(msg)
        self.take(t, self.checker.validate(t))

    def sims_batch(self) -> bool:
        """Free-running sims publish batches (counted at most every half second)."""
        n, when = self.batch_senders
        now = time.monotonic()
        if now - when > 0.5:
            n = self.count_publishers(topics.TRANSITION_BATCHES)
            self.batch_senders = (n, now)
        return n > 0

    def on_batch(self, msg: TransitionBatch) -> None:
        """The transitions of a batch, each as if it came alone (its seq judged by the receiver), converted and
        validated column by column."""
        b = BatchColumns(msg)
        rows = b.rows()
        if self.batch_valid(b):
            for t in rows:
                self.take(t, None)
        else:  # which rows, and why, one by one
            for t in rows:
                self.take(t, self.checker.validate(t) or self.batch_problem(b))

    def batch_valid(self, b: BatchColumns) -> bool:
        """Every row of `b` passes the checker (task, dims, finite values), judged on whole columns."""
        c, dims = (
            self.checker,
            {"obs": self.checker.obs_dim, "action": self.checker.act_dim, "next_obs": self.checker.obs_dim},
        )
        if b.ragged or b.strings.get("task") != c.task:
            return False
        if any(b.cols[name].shape[1] != dim for name, dim in dims.items()):
            return False
        return all(bool(np.isfinite(b.cols[name]).all()) for name in (*dims, "reward", "true_reward"))

    @staticmethod
    def batch_problem(b: BatchColumns) -> tuple[str, str] | None:
        """A column whose length fits no row count (its rows are unknown)."""
        scalar = [name for name in b.ragged if b.cols[name].ndim == 1]
        return ("shape", f"batch column {scalar[0]} has no value per row ({b.n} rows)") if scalar else None

    def take(self, t: TransitionData, problem: tuple[str, str] | None) -> None:
        """One received transition: the receiver's verdict, then trained on, queued or rejected."""
        receipt = self.receiver.receive(t.actor_id, t.seq, problem)
        for a in receipt.acks:
            self.ack_pub.publish(self.ack_msg(a))
        if receipt.note:
            (self.get_logger().warning if receipt.warning else self.get_logger().info)(receipt.note)
        c = self.counters
        c.received += 1
        if receipt.verdict == "drop":
            return  # go-back-N: the sim re-sends from the seq asked for
        if not receipt.ok:
            return self.reject(receipt.kind, f"{self.checker.where(t)}: {receipt.reason}")
        c.accepted, c.last_seq, c.gaps = c.accepted + 1, t.seq, c.gaps + receipt.gap
        if receipt.gap:
            self.get_logger().warning(f"{self.checker.where(t)}: {receipt.reason}")
        if not self.ready:
            self.queue.append(t)
            return
        self.consume(t)

    def consume(self, t: TransitionData) -> None:
        """Train on one accepted transition (lockstep: its K updates, then the ack). Past the step budget
        (RunSession.consume judges it) a transition is not trained on; lockstep acks it with the count, which
        tells its sim that the budget is reached."""
        total = self.params.run.total_steps
        report = self.session.consume(t, self.lockstep)
        if report.past_budget:
            if self.receiver.past_budget() == 1:
                self.get_logger().info(
                    f"step budget reached ({self.core.env_steps} transitions); later ones (first: "
                    f"seq {t.seq} from {t.actor_id!r}) are not trained on"
                )
            if self.lockstep:
                self.ack_pub.publish(self.ack_msg(self.receiver.ack(t.actor_id, t.seq)))
            return
        ack_due = self.receiver.consumed_one(t.actor_id, t.seq, self.core.env_steps, total)
        self.maybe_checkpoint()  # before the ack, which then tells the sim it may forget the transition
        if ack_due:  # lockstep first: the sim asks for the next action while the weights travel (the actor waits)
            self.ack_pub.publish(self.ack_msg(self.receiver.ack(t.actor_id, t.seq)))
        if self.lockstep:
            self.report(report)
        elif (
            self.train_timer is not None
            and self.train_timer.is_canceled()
            and self.session.update_budget(self.params["replay_ratio"]) > 0
        ):
            self.train_timer.reset()  # updates are due again
        self.check_done()

    def ack_msg(self, a: AckData) -> TrainerAck:
        """The TrainerAck of a receiver's ack, with this learner's counts and the evaluations the sim may forget
        (those in the latest checkpoint; without checkpoints, those recorded)."""
        core = self.core
        durable_eval = (
            self.durable_eval
            if self.session.checkpoint_path is not None
            else max(self.session.evaluated_steps, default=-1)
        )
        return ack_msg(
            a.actor_id,
            a.seq,
            core.env_steps,
            core.update_steps,
            core.policy_version,
            self.run_id,
            self.incarnation,
            a.next_seq,
            a.durable_seq,
            durable_eval,
            a.nack,
        )

    def report(self, report: CoreReport) -> None:
        if report.weights is not None:
            self.publish_weights(report.weights)
        if report.updates and self.state == "warmup":
            self.set_state("training")

    def publish_weights(self, weights) -> None:
        weights.run_id, weights.incarnation = self.run_id, self.incarnation
        self.policy_pub.publish(weights_to_msg(weights))

    def train_slice(self) -> None:
        """Free-running: updates as fast as possible, at most replay_ratio per transition after warm-up."""
        if not self.ready or self.state == "done":  # done: the final checkpoint holds every update made
            return
        ratio = self.params["replay_ratio"]
        deadline = time.perf_counter() + TRAIN_SLICE
        while time.perf_counter() < deadline and self.session.update_budget(ratio) > 0:
            self.report(self.session.update(1))
        if self.session.finished:
            self.check_done()
        if self.state != "done" and self.train_timer is not None and self.session.update_budget(ratio) <= 0:
            self.train_timer.cancel()  # nothing due until the next transition (consume() re-arms it): no idle calls

    def on_tick(self) -> None:
        """Report a wait for demonstrations; nacks again and (free-running) the position; the run-end rules."""
        if not self.ready and self.fit is None and self.collector is not None:
            self.session.receiving_demonstrations(len(self.collector.transitions), topics.DEMONSTRATIONS)
            if time.monotonic() - self.waiting_logged > 10.0:
                self.waiting_logged = time.monotonic()
                self.get_logger().info(
                    f"still waiting for demonstrations: {len(self.collector.transitions)} received, "
                    f"{len(self.queue)} transitions queued"
                )
        for a in self.receiver.tick(done=self.state == "done"):
            self.ack_pub.publish(self.ack_msg(a))
        self.check_done(tick=True)

    # ---- results, end of run --------------------------------------------------------------------------
    def on_evaluation(self, msg: EvaluationResult) -> None:
        if msg.task != self.params.run.task:
            self.counters.received += 1
            return self.reject("task", f"evaluation at step {msg.env_step} for task {msg.task!r}")
        record = msg_to_evaluation(msg, self.session.commit)
        try:
            if not self.session.record_evaluation(record):
                return  # a re-sent result
        except ResultsConflict as e:
            self.get_logger().error(str(e))
            return self.check_done()
        self.get_logger().info(
            f"evaluation at step {record.env_step} (policy v{record.policy_version}): "
            f"{record.mean_return:.1f} +- {record.std_return:.1f}"
        )
        self.check_done()

    def on_status(self, msg: Status) -> None:
        if msg.node == self.get_name():
            return
        if msg.node == self.params["demo_marker_node"] and msg.state == topics.DEMOS_DONE_STATE:
            if self.collector is not None and not self.ready and self.collector.expected is None:
                self.get_logger().info(f"end marker from {msg.node}: {msg.demo_size} demonstration transitions")
                self.collector.marker(msg.demo_size, time.monotonic())
            return
        if msg.state == "done" and msg.env_step >= self.params.run.total_steps:
            self.receiver.sims_done()

    def check_done(self, tick: bool = False) -> None:
        """Done once the step budget is consumed and, with evaluations, the final one (at total_steps) is in:
        the run's end, for one pair or a fleet, in both modes; or, short of that, some seconds after the sims'
        done (Receiver.end)."""
        if self.state in ("done", "error"):
            return
        finished = self.session.finished
        updates_left = finished and not self.lockstep and self.session.update_budget(self.params["replay_ratio"]) > 0
        end = self.receiver.end(finished, updates_left, tick)
        if end is not None:
            self.done(end)

    def done(self, end: End) -> None:
        if self.state == "done":
            return
        if self.session.checkpoint_path is not None:
            self.checkpoint()
        self.session.close()
        self.closed = True
        core, r, total = self.core, self.receiver, self.params.run.total_steps
        self.set_state("done")
        self.get_logger().info(
            f"done: {core.env_steps} transitions, {core.update_steps} updates, policy "
            f"v{core.policy_version} in {time.monotonic() - self.started:.1f} s; "
            f"{self.counters.rejected} rejected, {self.counters.gaps} missing; consumed per actor: "
            f"{r.stats.per_actor(r.consumed)}; {r.stats.past_budget} past the budget"
        )
        if rate := r.stats.rate(core.env_steps):
            self.get_logger().info(rate)
        problems = [p for p in (r.losses(), self.session.results_problems()) if p]
        if not end.complete:
            lacking = (
                f"{core.env_steps} of {total} transitions consumed"
                if core.env_steps < total
                else f"the final evaluation (step {total}) did not arrive"
            )
            problems.insert(0, f"{end.reason}; {lacking}")
        if problems:
            self.get_logger().error(f"run incomplete, exiting with code 1: {'; '.join(problems)}")
        if self.params["exit_on_done"]:
            self.finish(1 if problems else 0)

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
        if not self.closed:
            self.closed = True
            if self.state not in ("done", "error") and self.session.checkpoint_path is not None and self.ready:
                self.checkpoint()
                self.get_logger().info(
                    f"stopped: checkpoint at {self.core.env_steps} transitions, "
                    f"{self.core.update_steps} updates in {self.session.checkpoint_path}"
                )
            self.session.close()
        super().close()


def main(args: list[str] | None = None) -> int:
    return node_main(LearnerNode, args)


if __name__ == "__main__":
    sys.exit(main())
