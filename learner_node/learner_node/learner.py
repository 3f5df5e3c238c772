"""The learner node: owns the TrainingCore (DAC or a baseline), validates every transition from
/dac/transitions, trains, and publishes versioned PolicyWeights on /dac/policy every W updates; in
lockstep mode a TrainerAck per transition once its K updates are done. Demonstrations come from a file
(`demos:=bag-or.npz`) or the /dac/demonstrations stream (complete on the player's end marker, on
`demo_count`, or after `demo_idle_timeout` s without a new one); DAC starts updating only once they are set.
Evaluation rows go to `results` (CSV), checkpoints to `checkpoint_dir`, resumed from there on start.

Usage (after `bash scripts/setup.sh && source scripts/env.sh`):
    ros2 run learner_node learner_node --ros-args -p task:=Hopper-v5 -p demos:=bags/hopper \
        -p results:=runs/hopper.csv -p checkpoint_dir:=runs/ckpt
"""

from __future__ import annotations

import sys
import time
from collections import deque
from pathlib import Path

import torch
from dac_msgs.msg import EvaluationResult, PolicyWeights, Status, TrainerAck, Transition

from dac_ros.core import CoreReport, TrainingCore
from dac_ros.envs import env_spec
from dac_ros.hooks import RunHooks
from dac_ros.ros import topics
from dac_ros.ros.checks import DemoCollector, TransitionChecker
from dac_ros.ros.convert import ack_msg, msg_to_evaluation, msg_to_transition, status_msg, weights_to_msg
from dac_ros.ros.node_main import DacNode
from dac_ros.ros.node_main import main as node_main
from dac_ros.session import RunSession
from dac_ros.types import Transition as TransitionData

SETTINGS = ["mode", "run_id", "status_period", "exit_on_done", "threads", "replay_ratio", "demo_count",
            "demo_idle_timeout", "demo_marker_node"]
TRAIN_SLICE = 0.02
"""Free-running: seconds of updates per timer callback before incoming messages are served again."""
DONE_GRACE = 2.0
"""Free-running: seconds after the sim's 'done' for in-flight transitions before the learner stops."""
LOCKSTEP_DONE_GRACE = 10.0
"""Lockstep: seconds after the sim's 'done' before the learner stops without its last messages."""


class LearnerViz(RunHooks):
    """The learner's part of the run's Rerun recording (the sim and actor nodes log theirs)."""

    def __init__(self, viz):
        self.viz = viz

    def on_demonstrations(self, update_step: int, env_step: int, demo_stats: dict[str, float]) -> None:
        self.viz.log_support(update_step, None, demo_stats.get("rnd/support_on_demos"))

    def on_learner(self, update_step, env_step, stats, replay_size, policy_version) -> None:
        self.viz.log_learner(update_step, env_step, stats, replay_size=replay_size, policy_version=policy_version)


class LearnerNode(DacNode):
    def __init__(self):
        super().__init__("learner", SETTINGS)
        p, run = self.params, self.params.run
        if p["threads"]:
            torch.set_num_threads(p["threads"])
        self.lockstep = p["mode"] == "lockstep"
        spec = env_spec(run.task)
        checkpoint_path = Path(run.checkpoint_dir) / "learner" if run.checkpoint_dir else None
        self.session = RunSession(run, spec, checkpoint_path=checkpoint_path, hooks=[LearnerViz(self.viz)],
                                  log=self.get_logger().info)
        self.checker = TransitionChecker(run.task, spec.obs_dim, spec.act_dim, counters=self.counters)
        self.consumed: dict[str, int] = {}  # last consumed (trained on, acked) seq per actor
        self.queue: deque[TransitionData] = deque()  # accepted, waiting for the demonstrations
        self.sim_done_at: float | None = None
        self.waiting_logged = time.monotonic()
        self.started = time.monotonic()
        resumed = self.session.resume()
        if resumed is not None:
            _, extra = resumed
            self.checker.last_seq = {k: int(v) for k, v in extra.get("last_seq", {}).items()}
            self.consumed = {k: int(v) for k, v in extra.get("consumed", {}).items()}

        self.collector: DemoCollector | None = None
        if not self.session.load_demonstrations():
            demo_checker = TransitionChecker(run.task, spec.obs_dim, spec.act_dim, "demonstration",
                                             counters=self.counters)
            self.collector = DemoCollector(demo_checker, p["demo_count"], p["demo_idle_timeout"])
            self.create_subscription(Transition, topics.DEMONSTRATIONS, self.on_demonstration,
                                     topics.DEMONSTRATIONS_QOS)
            self.create_timer(0.1, self.check_demonstrations)
            self.get_logger().info(f"waiting for demonstrations on {topics.DEMONSTRATIONS}")

        self.policy_pub = self.create_publisher(PolicyWeights, topics.POLICY, topics.POLICY_QOS)
        self.ack_pub = self.create_publisher(TrainerAck, topics.TRAINER_ACK, topics.STEP_QOS)
        self.create_subscription(Transition, topics.TRANSITIONS, self.on_transition, topics.TRANSITIONS_QOS)
        self.create_subscription(EvaluationResult, topics.EVALUATIONS, self.on_evaluation, topics.RESULTS_QOS)
        self.create_subscription(Status, topics.STATUS, self.on_status, topics.STATUS_SUB_QOS)
        if not self.lockstep:
            self.create_timer(0.001, self.train_slice)
        self.create_timer(0.5, self.on_tick)
        if self.session.ready:
            self.session.start()
        self.publish_weights(self.core.weights())
        self.set_state(self.train_state())
        self.get_logger().info(f"{p['mode']} mode; policy v{self.core.policy_version} published; "
                               f"{self.core.env_steps} transitions consumed so far")

    @property
    def core(self) -> TrainingCore:
        return self.session.core

    # ---- Status ---------------------------------------------------------------------------------------
    @property
    def ready(self) -> bool:
        """Demonstrations set (or not needed): transitions may be consumed."""
        return self.session.ready

    def train_state(self) -> str:
        if not self.ready:
            return topics.LEARNER_DEMOS_STATE
        return "warmup" if self.core.update_steps == 0 else "training"

    def status(self) -> Status:
        core = self.core
        demo_size = core.demo_size if self.collector is None or self.ready else len(self.collector.transitions)
        return status_msg(self.get_name(), self.state, self.counters, env_step=core.env_steps,
                          update_step=core.update_steps, policy_version=core.policy_version,
                          replay_size=len(core.algo.replay), demo_size=demo_size)

    # ---- demonstrations -------------------------------------------------------------------------------
    def on_demonstration(self, msg: Transition) -> None:
        if self.ready:
            self.counters.received += 1
            return self.reject("duplicate", f"demonstration seq {msg.seq} from {msg.actor_id!r}: the demonstration "
                                            f"set is already complete ({self.core.demo_size} transitions)")
        verdict = self.collector.add(msg_to_transition(msg), time.monotonic())
        if not verdict.ok:
            self.log_rejection(verdict.kind, verdict.reason)
        elif verdict.gap:
            self.get_logger().warning(verdict.reason)

    def check_demonstrations(self) -> None:
        if self.ready or self.collector is None or not self.collector.complete(time.monotonic()):
            return
        try:
            demos = self.collector.demonstrations(self.params.run.demo_trajectories)
        except ValueError as e:
            self.reject("other", f"demonstration stream unusable: {e}; waiting for more")
            self.collector.done_reason = ""
            return
        self.set_demonstrations(demos, f"{topics.DEMONSTRATIONS} ({self.collector.done_reason})")
        while self.queue:
            self.consume(self.queue.popleft())

    def set_demonstrations(self, demos, source: str) -> None:
        self.session.set_demonstrations(demos, source)
        self.session.start()
        self.set_state(self.train_state())

    # ---- transitions ----------------------------------------------------------------------------------
    def on_transition(self, msg: Transition) -> None:
        t = msg_to_transition(msg)
        verdict = self.checker.check(t)
        if not verdict.ok:
            self.log_rejection(verdict.kind, verdict.reason)
            if verdict.kind == "duplicate" and self.lockstep and t.seq <= self.consumed.get(t.actor_id, -1):
                self.ack(t)  # the sim re-sent it: its ack was lost or late
            return
        if verdict.gap:
            self.get_logger().warning(verdict.reason)
        if not self.ready:
            self.queue.append(t)
            return
        self.consume(t)

    def consume(self, t: TransitionData) -> None:
        """Train on one accepted transition (lockstep: its K updates, then the ack)."""
        report = self.session.consume(t, self.lockstep)
        self.consumed[t.actor_id] = t.seq
        if self.lockstep:
            self.ack(t)  # first: the sim asks for the next action while the weights travel (the actor waits)
            self.report(report)
        self.maybe_checkpoint()
        self.check_done()

    def ack(self, t: TransitionData) -> None:
        core = self.core
        self.ack_pub.publish(ack_msg(t.actor_id, t.seq, core.env_steps, core.update_steps, core.policy_version))

    def report(self, report: CoreReport) -> None:
        if report.weights is not None:
            self.publish_weights(report.weights)
        if report.updates and self.state == "warmup":
            self.set_state("training")

    def publish_weights(self, weights) -> None:
        self.policy_pub.publish(weights_to_msg(weights))

    def train_slice(self) -> None:
        """Free-running: updates as fast as possible, at most replay_ratio per transition after warm-up."""
        if not self.ready:
            return
        ratio = self.params["replay_ratio"]
        deadline = time.perf_counter() + TRAIN_SLICE
        while time.perf_counter() < deadline and self.session.update_budget(ratio) > 0:
            self.report(self.session.update(1))

    def on_tick(self) -> None:
        """Report a wait for demonstrations; stop some seconds after the sim's 'done' (free-running; lockstep
        only if something never came)."""
        if not self.ready and self.collector is not None and time.monotonic() - self.waiting_logged > 10.0:
            self.waiting_logged = time.monotonic()
            self.get_logger().info(f"still waiting for demonstrations: {len(self.collector.transitions)} received, "
                                   f"{len(self.queue)} transitions queued")
        grace = DONE_GRACE if not self.lockstep else LOCKSTEP_DONE_GRACE
        if self.sim_done_at is not None and time.monotonic() - self.sim_done_at > grace:
            if self.lockstep:
                self.get_logger().warning(f"the sim is done but {self.core.env_steps} of "
                                          f"{self.params.run.total_steps} transitions or the final evaluation "
                                          f"did not arrive; stopping")
            self.done()

    # ---- results, end of run --------------------------------------------------------------------------
    def on_evaluation(self, msg: EvaluationResult) -> None:
        if msg.task != self.params.run.task:
            self.counters.received += 1
            return self.reject("task", f"evaluation at step {msg.env_step} for task {msg.task!r}")
        record = msg_to_evaluation(msg, self.session.commit)
        if not self.session.record_evaluation(record):
            return  # a re-sent result
        self.get_logger().info(f"evaluation at step {record.env_step} (policy v{record.policy_version}): "
                               f"{record.mean_return:.1f} +- {record.std_return:.1f}")
        self.check_done()

    def on_status(self, msg: Status) -> None:
        if msg.node == self.get_name():
            return
        if msg.node == self.params["demo_marker_node"] and msg.state == topics.DEMOS_DONE_STATE:
            if self.collector is not None and not self.ready and self.collector.expected is None:
                self.get_logger().info(f"end marker from {msg.node}: {msg.demo_size} demonstration transitions")
                self.collector.marker(msg.demo_size, time.monotonic())
            return
        if msg.state == "done" and msg.env_step >= self.params.run.total_steps and self.sim_done_at is None:
            self.sim_done_at = time.monotonic()
            if self.lockstep:
                self.check_done()

    def check_done(self) -> None:
        """Lockstep: done once the final evaluation is in (it follows the last ack), or, without
        evaluations, once the sim reports done."""
        if self.state == "done" or not self.lockstep:
            return
        if self.params.run.eval_episodes > 0:
            if self.session.finished:
                self.done()
        elif self.sim_done_at is not None:
            self.done()

    def done(self) -> None:
        if self.state == "done":
            return
        if self.session.checkpoint_path is not None:
            self.checkpoint()
        self.session.close()
        core = self.core
        self.set_state("done")
        self.get_logger().info(f"done: {core.env_steps} transitions, {core.update_steps} updates, policy "
                               f"v{core.policy_version} in {time.monotonic() - self.started:.1f} s; "
                               f"{self.counters.rejected} rejected, {self.counters.gaps} missing")
        if self.params["exit_on_done"]:
            self.finish(0)

    # ---- checkpoint / resume --------------------------------------------------------------------------
    def maybe_checkpoint(self) -> None:
        if self.session.checkpoint_due():
            self.checkpoint()

    def checkpoint(self) -> None:
        self.session.checkpoint(extra_state={"last_seq": self.checker.last_seq, "consumed": self.consumed})


def main(args: list[str] | None = None) -> int:
    return node_main(LearnerNode, args)


if __name__ == "__main__":
    sys.exit(main())
