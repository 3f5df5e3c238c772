"""The actor node: owns a PolicyActor, keeps the latest policy weights from /dac/policy (reliable +
transient_local, so a late or restarted actor gets the latest at once) and answers every Observation with
an Action: uniform random in warm-up, the deterministic mean in evaluation, a policy sample otherwise.

Usage (after `bash scripts/setup.sh && source scripts/env.sh`):
    ros2 run sim_node actor_node --ros-args -p task:=Hopper-v5 -p seed:=0
An Observation is answered only once the actor holds its min_policy_version (lockstep: every step's; free-running:
the final evaluation's, docs/ros.md). A re-sent
Observation (same seq) gets the same cached Action again: no new random draw. In a fleet, `-p pair:=i` (i > 0)
serves /dac/pair<i>/observation with actor id actor<i> and seed + i * 15485863 (docs/ros.md, "A fleet").
"""

from __future__ import annotations

import sys

import torch
from dac_msgs.msg import Action, Observation, PolicyWeights, Status

from dac_ros.envs import env_spec
from dac_ros.link.answers import Answers, run_over
from dac_ros.ros import topics
from dac_ros.ros.checks import check_policy_arch, check_vector
from dac_ros.ros.convert import action_msg, msg_to_weights, np32, status_msg
from dac_ros.ros.node_main import DacNode
from dac_ros.ros.node_main import main as node_main
from dac_ros.run.actor import PolicyActor
from dac_ros.weights import WeightsError

SETTINGS = ["mode", "actor_id", "pair", "run_id", "status_period", "exit_on_done", "threads"]


class ActorNode(DacNode):
    def __init__(self):
        super().__init__("actor", SETTINGS)
        p, run = self.params, self.params.run
        torch.set_num_threads(p["threads"] or 1)
        self.pair = p["pair"]
        self.actor_id = topics.pair_actor_id(self.pair, p["actor_id"])
        spec = env_spec(run.task)
        self.obs_dim, self.act_dim = spec.obs_dim, spec.act_dim
        self.actor = PolicyActor(
            spec, seed=topics.pair_seed(run.seed, self.pair), run_id=self.run_id
        )  # weights of this run's learner only
        self.answers: Answers[Observation, Action] = Answers()  # by seq; the one held for its policy
        self.sim_done = False
        self.env_step = 0  # of the latest Observation (the time of the actor's Rerun series)
        self.action_pub = self.create_publisher(Action, topics.pair_topic(topics.ACTION, self.pair), topics.STEP_QOS)
        self.create_subscription(PolicyWeights, topics.POLICY, self.on_weights, topics.POLICY_SUB_QOS)
        self.create_subscription(
            Observation, topics.pair_topic(topics.OBSERVATION, self.pair), self.on_observation, topics.STEP_QOS
        )
        self.create_subscription(Status, topics.STATUS, self.on_status, topics.STATUS_SUB_QOS)
        self.set_state("waiting")

    def status(self) -> Status:
        return status_msg(
            self.get_name(), self.state, self.counters, policy_version=self.actor.version, run_id=self.run_id
        )

    def on_weights(self, msg: PolicyWeights) -> None:
        self.counters.received += 1
        if msg.run_id != self.run_id:
            return self.reject(
                "peer", f"policy weights v{msg.version} of run {msg.run_id!r}, this actor serves run {self.run_id!r}"
            )
        problem = check_policy_arch(msg.layout, self.params.algo.hidden) if msg.task == self.actor.task else ""
        if problem:
            return self.reject("task", f"policy weights v{msg.version} from {msg.algorithm or '?'}: {problem}")
        try:
            self.actor.load_weights(msg_to_weights(msg))
        except WeightsError as e:  # the held policy stays
            return self.reject(e.kind, str(e))
        self.counters.accepted += 1
        self.viz.log_scalars(f"actor/{self.actor_id}", {"policy_version": msg.version}, env_step=self.env_step)
        if self.state == "waiting" or msg.incarnation != self.incarnation:
            self.get_logger().info(
                f"policy v{msg.version} received ({len(msg.data)} floats"
                + (", a restarted learner's" if self.incarnation else "")
                + ")"
            )
            self.incarnation = msg.incarnation
            self.set_state("acting")
        held = self.answers.release(self.actor.version)
        if held is not None:
            self.answer(held)

    def on_observation(self, msg: Observation) -> None:
        if msg.actor_id != self.actor_id:
            return  # another sim/actor pair's
        c = self.counters
        c.received += 1
        self.env_step = msg.env_step
        cached = self.answers.again(msg.seq)
        if cached is not None:  # the sim re-sent it: same answer, no new random draw
            c.duplicates += 1
            self.action_pub.publish(cached)
            return
        if self.answers.is_waiting(msg.seq):
            c.duplicates += 1
            return
        problem = check_vector("obs", np32(msg.obs), self.obs_dim)
        if problem:
            return self.reject(problem[0], f"observation seq {msg.seq} (episode {msg.episode_id}): {problem[1]}")
        if not self.answers.hold(msg, msg.seq, msg.min_policy_version, self.actor.version):
            self.answer(msg)

    def answer(self, msg: Observation) -> None:
        action = self.actor.act(np32(msg.obs), deterministic=msg.evaluation, warmup=msg.warmup)
        reply = action_msg(msg, self.actor_id, action, 0 if msg.warmup else self.actor.version)
        self.answers.answered(msg.seq, reply)
        self.action_pub.publish(reply)
        self.counters.accepted += 1
        self.counters.last_seq = msg.seq

    def on_status(self, msg: Status) -> None:
        """Exit once the run is over (`dac_ros.link.answers.run_over`)."""
        learner_done = msg.incarnation > 0 and msg.run_id == self.run_id
        mine = msg.node == self.get_name()
        if not self.sim_done and run_over(mine, msg.state, msg.env_step, self.params.run.total_steps, learner_done):
            self.sim_done = True
            self.get_logger().info(f"{msg.node} is done; actor stopping")
            self.set_state("done")
            if self.params["exit_on_done"]:
                self.finish(0)


def main(args: list[str] | None = None) -> int:
    return node_main(ActorNode, args)


if __name__ == "__main__":
    sys.exit(main())
