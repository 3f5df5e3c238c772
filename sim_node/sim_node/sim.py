"""The sim node: owns a SimLoop (MuJoCo task with the delayed reward, and the evaluation environment),
asks the actor for every action over /dac/observation -> /dac/action, and publishes what each step gives:
Transition (training steps), EpisodeResult, EvaluationResult; Status periodically.

Usage (after `bash scripts/setup.sh && source scripts/env.sh`; with an actor and a learner running):
    ros2 run sim_node sim_node --ros-args -p task:=Hopper-v5 -p seed:=0 -p mode:=lockstep
Lockstep (default): after each Transition the sim waits for the learner's TrainerAck before the next
Observation, and asks the actor for the acked policy version. Free-running: no acks, own pace (rate_hz), the
transitions in batches (dac_msgs/TransitionBatch on /dac/transition_batches, `dac_ros.link.Batcher`: flushed at
BATCH_SIZE, after BATCH_WINDOW s or at an episode's end; each transition keeps its seq; docs/ros.md, "Batched
transport").
Every decision (the step cycle, the delivery protocol's log and re-sends, the run's end, the evaluation schedule,
the checkpoint) is `dac_ros.run.simloop.SimRun`; this node moves its messages (docs/ros.md, "Faults and
restarts").
A fleet: `-p pair:=i` (i > 0) gives the pair its own topics, actor id and seed; only pair 0 evaluates, at the
steps of the run's schedule its own or the learner's step count reaches first; every sim stops once the
learner's step budget is reached and ends with the learner (docs/ros.md, "A fleet").
"""

from __future__ import annotations

import sys
import time

from dac_msgs.msg import (
    Action,
    EpisodeResult,
    EvaluationResult,
    Observation,
    Status,
    TrainerAck,
    Transition,
    TransitionBatch,
)

from dac_ros.ros import topics
from dac_ros.ros.checks import check_action
from dac_ros.ros.convert import (
    episode_to_msg,
    evaluation_to_msg,
    np32,
    request_to_msg,
    status_msg,
    transition_to_msg,
    transitions_to_batch,
)
from dac_ros.ros.node_main import DacNode
from dac_ros.ros.node_main import main as node_main
from dac_ros.run import simloop
from dac_ros.run.evaluation import EpisodeRecord, EvaluationRecord
from dac_ros.run.simloop import ActRequest, SimLoop, SimRun, StepResult
from dac_ros.types import Transition as TransitionRecord

SETTINGS = [
    "mode",
    "actor_id",
    "pair",
    "transition_readers",
    "run_id",
    "status_period",
    "exit_on_done",
    "action_timeout",
    "ack_timeout",
    "rate_hz",
]


class SimNode(DacNode):
    """The transport of a SimRun (its `SimWire`): subscriptions hand it what arrives, its calls are published."""

    def __init__(self):
        super().__init__("sim", SETTINGS)
        p, run = self.params, self.params.run
        self.lockstep = p["mode"] == "lockstep"
        self.pair = p["pair"]
        self.actor_id = topics.pair_actor_id(self.pair, p["actor_id"])
        evaluator = self.pair == 0  # one evaluation schedule per run: pair 0's sim runs it
        # every sim may take the whole budget (total_steps) itself; the learner's count ends a fleet's run
        loop = SimLoop(
            run.task,
            topics.pair_seed(run.seed, self.pair),
            run.reward_delay,
            run.total_steps,
            p.algo.warmup_steps,
            run.eval_interval,
            run.eval_episodes if evaluator else 0,
            actor_id=self.actor_id,
            algorithm=run.algorithm,
        )
        self.run = SimRun(
            loop,
            self,
            time.monotonic,
            lockstep=self.lockstep,
            evaluator=evaluator,
            paced=not self.lockstep and p["rate_hz"] > 0,
            exit_on_done=p["exit_on_done"],
            checkpoint_dir=run.checkpoint_dir,
            checkpoint_interval=run.checkpoint_interval,
        )
        self.obs_topic, self.action_topic = (
            topics.pair_topic(t, self.pair) for t in (topics.OBSERVATION, topics.ACTION)
        )
        self.obs_pub = self.create_publisher(Observation, self.obs_topic, topics.STEP_QOS)
        self.transition_pub = self.create_publisher(Transition, topics.TRANSITIONS, topics.TRANSITIONS_QOS)
        # free-running: batches (lockstep: one Transition per message, each waiting for its ack)
        self.batch_pub = self.create_publisher(
            TransitionBatch, topics.TRANSITION_BATCHES, topics.TRANSITION_BATCHES_QOS
        )
        self.episode_pub = self.create_publisher(EpisodeResult, topics.EPISODES, topics.RESULTS_QOS)
        self.evaluation_pub = self.create_publisher(EvaluationResult, topics.EVALUATIONS, topics.RESULTS_QOS)
        self.action_sub = self.create_subscription(Action, self.action_topic, self.on_action, topics.STEP_QOS)
        # both modes: lockstep acks, and (free-running too) the learner's durable position and its nacks
        self.ack_sub = self.create_subscription(TrainerAck, topics.TRAINER_ACK, self.on_ack, topics.ACK_QOS)
        self.create_subscription(Status, topics.STATUS, self.on_status, topics.STATUS_SUB_QOS)
        self.create_timer(0.01, self.on_tick)
        if self.run.paced:
            self.create_timer(1.0 / p["rate_hz"], self.run.rate_tick)
        self.set_state(self.run.state)
        self.get_logger().info(
            f"{p['mode']} mode, actor {self.actor_id!r}"
            + (
                f" (pair {self.pair}: {self.obs_topic}, {self.action_topic}, seed {loop.seed}, no evaluations)"
                if self.pair
                else ""
            )
            + f", {run.total_steps} steps from step {loop.env_step}; waiting for the actor "
            f"and the learner"
        )

    def status(self) -> Status:
        return status_msg(
            self.get_name(),
            self.state,
            self.counters,
            env_step=self.run.loop.env_step,
            update_step=self.run.update_step,
            policy_version=self.run.min_policy_version,
            run_id=self.run_id,
        )

    # ---- what arrives ---------------------------------------------------------------------------------
    def on_action(self, msg: Action) -> None:
        c = self.counters
        c.received += 1
        where = f"action seq {msg.seq} from {msg.actor_id!r}"
        if msg.actor_id != self.actor_id:
            return self.reject("task", f"{where}: this sim serves actor {self.actor_id!r}")
        action = np32(msg.action)
        problem = check_action(action, self.run.loop.act_dim)
        if problem:
            return self.reject(problem[0], f"{where}: {problem[1]}")
        verdict = self.run.match(msg.seq, msg.episode_id)
        if verdict == simloop.DUPLICATE:
            c.duplicates += 1  # an answer to a re-sent Observation, already stepped
            return
        if verdict:
            return self.reject("task", f"{where}: {verdict}")
        c.accepted += 1
        c.last_seq = msg.seq
        self.run.act(action, msg.policy_version)

    def on_ack(self, msg: TrainerAck) -> None:
        """An ack (lockstep), a free-running learner's position, or a nack."""
        if msg.actor_id != self.actor_id:
            return  # another pair's
        if msg.run_id != self.run_id:
            self.counters.received += 1
            return self.reject(
                "peer",
                f"ack of seq {msg.seq} from a learner of run {msg.run_id!r}, this sim serves run {self.run_id!r}",
            )
        self.run.ack(
            msg.incarnation,
            msg.next_seq,
            msg.durable_seq,
            msg.durable_eval_step,
            msg.nack,
            msg.env_step,
            msg.policy_version,
            msg.update_step,
        )

    def on_status(self, msg: Status) -> None:
        if msg.run_id == self.run_id:
            self.run.learner_status(msg.node, msg.state, msg.incarnation, msg.env_step, self.params["status_period"])

    def on_tick(self) -> None:
        if not self.lockstep:  # a reader of single transitions that reads no batches: a recorder, a probe
            self.run.mirror = self.transition_pub.get_subscription_count() > self.batch_pub.get_subscription_count()
        self.run.tick(self.params["action_timeout"], self.params["ack_timeout"])

    # ---- SimWire: what the run sends ------------------------------------------------------------------
    def peers_ready(self) -> bool:
        """An actor and a learner are matched (free-running too: the first transitions must not go to nobody).
        Matched to this node's own readers, not merely seen in the graph: a learner's ack writer that the ack
        reader has not matched yet would lose the first ack, and the sim would re-send after ack_timeout."""
        actor = self.obs_pub.get_subscription_count() > 0 and self.action_sub.get_publisher_count() > 0
        readers = self.transition_pub.get_subscription_count() >= self.params["transition_readers"]
        if not self.lockstep:  # the learner's reader of batches too (it reads both topics)
            readers = readers and self.batch_pub.get_subscription_count() > 0
        learner = readers and self.ack_sub.get_publisher_count() > 0
        return actor and learner

    def publish_observation(self, req: ActRequest, min_policy_version: int) -> None:
        self.obs_pub.publish(request_to_msg(req, self.actor_id, min_policy_version))

    def publish_transition(self, t: TransitionRecord) -> None:
        self.transition_pub.publish(transition_to_msg(t))

    def publish_batch(self, ts: list[TransitionRecord]) -> None:
        self.batch_pub.publish(transitions_to_batch(ts))

    def publish_episode(self, e: EpisodeRecord) -> None:
        self.episode_pub.publish(episode_to_msg(e))

    def publish_evaluation(self, e: EvaluationRecord) -> None:
        self.evaluation_pub.publish(evaluation_to_msg(e))

    def log_step(self, loop: SimLoop, req: ActRequest | None, out: StepResult) -> None:
        self.viz.log_sim(loop, req, out)

    def info(self, line: str) -> None:
        self.get_logger().info(line)

    def warning(self, line: str) -> None:
        self.get_logger().warning(line)

    def timed_out(self, line: str) -> None:
        self.counters.gaps += 1
        self.log_rejection("timeout", line)

    def exit(self) -> None:
        if self.finished:
            return
        self.wait_for_all_acked(
            [self.transition_pub, self.batch_pub, self.evaluation_pub, self.episode_pub, self.status_pub], 5.0
        )
        self.finish(0)

    def close(self) -> None:
        """On a stop (SIGINT/SIGTERM) before the end: the run's final checkpoint, so a restart continues."""
        line = self.run.stop()
        if line:
            self.get_logger().info(line)
        super().close()


def main(args: list[str] | None = None) -> int:
    return node_main(SimNode, args)


if __name__ == "__main__":
    sys.exit(main())
