"""The learner node: owns the TrainingCore (DAC or a baseline), validates every transition from
/dac/transitions (and, from free-running sims, each transition of the batches on /dac/transition_batches),
trains, and publishes versioned PolicyWeights on /dac/policy every W updates; in
lockstep mode a TrainerAck per transition once its K updates are done. Demonstrations come from a file
(`demos:=bag-or.npz`) or the /dac/demonstrations stream (complete on the player's end marker, on
`demo_count`, or after `demo_idle_timeout` s without a new one); DAC starts updating only once they are set.
Evaluation rows go to `results` (CSV, each step once), checkpoints to `checkpoint_dir`, resumed from there on
start and written on a stop (SIGINT/SIGTERM). A fleet of sim/actor pairs feeds it on the shared topics; the run
ends when it consumed total_steps from all of them and recorded the final evaluation: it says `done`, and every
sim and actor ends (docs/ros.md, "A fleet"). A run that ends with transitions missing, short of its budget or
with an evaluation row refused exits with code 1 and says so in one line.

Every decision (the demonstrations and their fit thread, each transition's verdict with the delivery protocol's
`dac_ros.link.Receiver`, the acks, the update budget, the evaluation rows, the checkpoints, the run's end and its
exit code, the Status figures) is `dac_ros.run.learnerrun.LearnerRun`; this node moves its messages (docs/ros.md,
"Faults and restarts").

Usage (after `bash scripts/setup.sh && source scripts/env.sh`):
    ros2 run learner_node learner_node --ros-args -p task:=Hopper-v5 -p demos:=bags/hopper \
        -p results:=runs/hopper.csv -p checkpoint_dir:=runs/ckpt
"""

from __future__ import annotations

import json
import math
import sys
import time
from typing import TYPE_CHECKING, Any

import torch
from dac_msgs.msg import EvaluationResult, PolicyWeights, Status, TrainerAck, Transition, TransitionBatch
from std_msgs.msg import String

from dac_ros.link import Ack
from dac_ros.ros import topics
from dac_ros.ros.convert import BatchColumns, ack_msg, msg_to_evaluation, msg_to_transition, status_msg, weights_to_msg
from dac_ros.ros.node_main import DacNode
from dac_ros.ros.node_main import main as node_main
from dac_ros.run.hooks import RunHooks
from dac_ros.run.learnerrun import TICK_PERIOD, LearnerRun, learner_session
from dac_ros.weights import PolicyWeights as WeightsData

if TYPE_CHECKING:
    from dac_ros.viz import RunLogger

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


class LearnerViz(RunHooks):
    """The learner's part of the run's Rerun recording (the sim and actor nodes log theirs)."""

    def __init__(self, viz: RunLogger):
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
    """The transport of a LearnerRun (its `LearnerWire`): subscriptions hand it what arrives, its calls are
    published."""

    def __init__(self):
        super().__init__("learner", SETTINGS)
        p, run = self.params, self.params.run
        self.progress_pub = self.create_publisher(String, topics.PROGRESS, topics.PROGRESS_QOS)
        if p["threads"]:
            torch.set_num_threads(p["threads"])
        lockstep = p["mode"] == "lockstep"
        session = learner_session(run, [LearnerViz(self.viz), LearnerProgress(self)], self.get_logger().info)
        self.incarnation = time.time_ns() // 1_000_000
        self.run = LearnerRun(
            session,
            self,
            time.monotonic,
            lockstep=lockstep,
            counters=self.counters,
            replay_ratio=p["replay_ratio"],
            demo_count=p["demo_count"],
            demo_idle_timeout=p["demo_idle_timeout"],
            demo_marker_node=p["demo_marker_node"],
            exit_on_done=p["exit_on_done"],
        )
        session.warm_up()  # compile=true: the compile now, before the executor spins (not at the first update)

        self.policy_pub = self.create_publisher(PolicyWeights, topics.POLICY, topics.POLICY_QOS)
        self.ack_pub = self.create_publisher(TrainerAck, topics.TRAINER_ACK, topics.ACK_QOS)
        self._fit_timer: Any = None  # the rclpy timer of run.check_fit while the demonstrations are set
        self.run.begin()
        self.create_subscription(Transition, topics.TRANSITIONS, self.on_transition, topics.TRANSITIONS_QOS)
        self.create_subscription(
            TransitionBatch, topics.TRANSITION_BATCHES, self.on_batch, topics.TRANSITION_BATCHES_QOS
        )
        self.create_subscription(EvaluationResult, topics.EVALUATIONS, self.on_evaluation, topics.RESULTS_QOS)
        self.create_subscription(Status, topics.STATUS, self.on_status, topics.STATUS_SUB_QOS)
        self.train_timer = self.create_timer(0.001, self.run.train_slice) if not lockstep else None
        self.create_timer(TICK_PERIOD, self.run.tick)
        self.run.start()

    # ---- Status ---------------------------------------------------------------------------------------
    def status(self) -> Status:
        return status_msg(
            self.get_name(),
            self.state,
            self.counters,
            **self.run.status_values(),
            run_id=self.run_id,
            incarnation=self.incarnation,
        )

    def publish_status(self) -> None:
        super().publish_status()
        if hasattr(self, "run"):
            self.publish_progress(self.run.session.progress())

    def publish_progress(self, progress: dict) -> None:
        """`progress` (RunSession.progress) as JSON on /dac/progress, with this node's name and state."""
        values = {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in progress.items()}
        values.update(node=self.get_name(), state=self.state, run_id=self.run_id)
        self.progress_pub.publish(String(data=json.dumps(values)))

    def parameter_changed(self, name: str, value: Any) -> None:
        super().parameter_changed(name, value)
        if name == "replay_ratio" and hasattr(self, "run"):
            self.run.replay_ratio = value

    # ---- what arrives ---------------------------------------------------------------------------------
    def on_demonstration(self, msg: Transition) -> None:
        self.run.demonstration(msg_to_transition(msg))

    def on_transition(self, msg: Transition) -> None:
        if self.run.takes_singles():  # else a free-running sim's copy for a recorder: its batches carry it
            self.run.transition(msg_to_transition(msg))

    def on_batch(self, msg: TransitionBatch) -> None:
        self.run.batch(BatchColumns(msg))

    def on_evaluation(self, msg: EvaluationResult) -> None:
        self.run.evaluation(msg_to_evaluation(msg, self.run.session.commit))

    def on_status(self, msg: Status) -> None:
        if msg.node != self.get_name():
            self.run.peer_status(msg.node, msg.state, msg.demo_size, msg.env_step)

    # ---- LearnerWire: what the run sends --------------------------------------------------------------
    def publish_ack(self, ack: Ack, durable_eval: int) -> None:
        core = self.run.core
        self.ack_pub.publish(
            ack_msg(
                ack.actor_id,
                ack.seq,
                core.env_steps,
                core.update_steps,
                self.run.ack_policy_version(),
                self.run_id,
                self.incarnation,
                ack.next_seq,
                ack.durable_seq,
                durable_eval,
                ack.nack,
            )
        )

    def publish_weights(self, weights: WeightsData) -> None:
        weights.run_id, weights.incarnation = self.run_id, self.incarnation
        self.policy_pub.publish(weights_to_msg(weights))

    def info(self, line: str) -> None:
        self.get_logger().info(line)

    def warning(self, line: str) -> None:
        self.get_logger().warning(line)

    def error(self, line: str) -> None:
        self.get_logger().error(line)

    def batch_senders(self) -> int:
        return self.count_publishers(topics.TRANSITION_BATCHES)

    def subscribe_demonstrations(self) -> None:
        self.create_subscription(Transition, topics.DEMONSTRATIONS, self.on_demonstration, topics.DEMONSTRATIONS_QOS)
        self.create_timer(0.1, self.run.check_demonstrations)

    def watch_fit(self, on: bool) -> None:
        if on:
            self._fit_timer = self.create_timer(0.05, self.run.check_fit)
        elif self._fit_timer is not None:
            self.destroy_timer(self._fit_timer)
            self._fit_timer = None

    def train(self, on: bool) -> None:
        if self.train_timer is None:
            return
        if on:
            self.train_timer.reset()
        else:
            self.train_timer.cancel()

    def close(self) -> None:
        """On a stop (SIGINT/SIGTERM) before the end: the run's final checkpoint, then the results and Rerun
        flushed; a restart with the same parameters continues from there."""
        self.run.close()
        super().close()


def main(args: list[str] | None = None) -> int:
    return node_main(LearnerNode, args)


if __name__ == "__main__":
    sys.exit(main())
