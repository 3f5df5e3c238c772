"""The sim node: owns a SimLoop (MuJoCo task with the delayed reward, and the evaluation environment),
asks the actor for every action over /dac/observation -> /dac/action, and publishes what each step gives:
Transition (training steps), EpisodeResult, EvaluationResult; Status periodically.

Usage (after `bash scripts/setup.sh && source scripts/env.sh`; with an actor and a learner running):
    ros2 run sim_node sim_node --ros-args -p task:=Hopper-v5 -p seed:=0 -p mode:=lockstep
Lockstep (default): after each Transition the sim waits for the learner's TrainerAck before the next
Observation, and asks the actor for the acked policy version. Free-running: no acks, own pace (rate_hz).
"""

from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path

import numpy as np
from dac_msgs.msg import Action, EpisodeResult, EvaluationResult, Observation, Status, TrainerAck, Transition
from rclpy.duration import Duration

from dac_ros.ros import topics
from dac_ros.ros.checks import check_action
from dac_ros.ros.convert import (
    episode_to_msg,
    evaluation_to_msg,
    np32,
    request_to_msg,
    status_msg,
    transition_to_msg,
)
from dac_ros.ros.node_main import DacNode
from dac_ros.ros.node_main import main as node_main
from dac_ros.simloop import ActRequest, SimLoop

SETTINGS = ["mode", "actor_id", "run_id", "status_period", "exit_on_done", "action_timeout", "ack_timeout",
            "rate_hz"]


class SimNode(DacNode):
    def __init__(self):
        super().__init__("sim", SETTINGS)
        p, run = self.params, self.params.run
        self.lockstep = p["mode"] == "lockstep"
        self.actor_id = p["actor_id"]
        self.loop = SimLoop(run.task, run.seed, run.reward_delay, run.total_steps, p.algo.warmup_steps,
                            run.eval_interval, run.eval_episodes, actor_id=self.actor_id, algorithm=run.algorithm)
        self.min_policy_version = 1 if self.lockstep else 0  # lockstep: the learner's initial weights
        self.update_step = 0
        self.checkpoint_path = Path(run.checkpoint_dir) / f"sim_{self.actor_id}.json" if run.checkpoint_dir else None
        self.last_checkpoint_step = 0
        if self.checkpoint_path is not None and self.checkpoint_path.exists():
            self.restore(self.checkpoint_path)

        self.obs_pub = self.create_publisher(Observation, topics.OBSERVATION, topics.STEP_QOS)
        self.transition_pub = self.create_publisher(Transition, topics.TRANSITIONS, topics.TRANSITIONS_QOS)
        self.episode_pub = self.create_publisher(EpisodeResult, topics.EPISODES, topics.RESULTS_QOS)
        self.evaluation_pub = self.create_publisher(EvaluationResult, topics.EVALUATIONS, topics.RESULTS_QOS)
        self.create_subscription(Action, topics.ACTION, self.on_action, topics.STEP_QOS)
        if self.lockstep:
            self.create_subscription(TrainerAck, topics.TRAINER_ACK, self.on_ack, topics.STEP_QOS)
            self.create_subscription(Status, topics.STATUS, self.on_status, topics.STATUS_SUB_QOS)
        self.learner_busy_until = 0.0  # lockstep: the learner is collecting demonstrations until then
        self.busy_learner = ""

        self.request: ActRequest | None = None  # waiting for its Action
        self.obs_msg: Observation | None = None
        self.obs_sent = 0.0
        self.transition_msg: Transition | None = None  # lockstep: waiting for its TrainerAck
        self.transition_sent = 0.0
        self.stored_action: tuple[np.ndarray, int] | None = None  # free-running with rate_hz: next tick
        self.obs_resends = self.transition_resends = 0
        self.started = self.last_step = 0.0
        self.create_timer(0.01, self.on_tick)
        self.rate_timer = None
        if not self.lockstep and p["rate_hz"] > 0:
            self.rate_timer = self.create_timer(1.0 / p["rate_hz"], self.on_rate)
        self.set_state("waiting")
        self.get_logger().info(f"{p['mode']} mode, actor {self.actor_id!r}, {run.total_steps} steps from step "
                               f"{self.loop.env_step}; waiting for the actor and the learner")

    # ---- Status ---------------------------------------------------------------------------------------
    def status(self) -> Status:
        return status_msg(self.get_name(), self.state, self.counters, env_step=self.loop.env_step,
                          update_step=self.update_step, policy_version=self.min_policy_version)

    def step_state(self) -> str:
        if self.loop.done:
            return "done"
        if self.loop.evaluating:
            return "evaluating"
        return "warmup" if self.loop.env_step < self.loop.warmup_steps else "training"

    # ---- the step cycle -------------------------------------------------------------------------------
    def peers_ready(self) -> bool:
        """An actor and a learner are matched (free-running too: the first transitions must not go to nobody)."""
        actor = self.obs_pub.get_subscription_count() > 0 and self.count_publishers(topics.ACTION) > 0
        learner = self.transition_pub.get_subscription_count() > 0 and self.count_publishers(topics.TRAINER_ACK) > 0
        return actor and learner

    def next_request(self) -> None:
        """Ask the actor for the next action, or finish."""
        req = self.loop.request()
        if req is None:
            self.on_done()
            return
        self.request = req
        self.obs_msg = request_to_msg(req, self.actor_id, self.min_policy_version)
        self.obs_pub.publish(self.obs_msg)
        self.obs_sent = time.monotonic()
        self.set_state(self.step_state())

    def on_action(self, msg: Action) -> None:
        c = self.counters
        c.received += 1
        req = self.request
        where = f"action seq {msg.seq} from {msg.actor_id!r}"
        if msg.actor_id != self.actor_id:
            return self.reject("task", f"{where}: this sim serves actor {self.actor_id!r}")
        action = np32(msg.action)
        problem = check_action(action, self.loop.act_dim)
        if problem:
            return self.reject(problem[0], f"{where}: {problem[1]}")
        if req is None or msg.seq < req.seq:
            c.duplicates += 1  # an answer to a re-sent Observation, already stepped
            return
        if msg.seq != req.seq:
            return self.reject("task", f"{where}: no such request (pending seq {req.seq})")
        if msg.episode_id != req.episode_id:
            return self.reject("task", f"{where}: episode {msg.episode_id}, the request is episode {req.episode_id}")
        c.accepted += 1
        c.last_seq = msg.seq
        if self.rate_timer is not None:
            self.stored_action = (action, msg.policy_version)
        else:
            self.step(action, msg.policy_version)

    def step(self, action: np.ndarray, policy_version: int) -> None:
        req, self.request = self.request, None
        out = self.loop.feed(action, policy_version)
        self.viz.log_sim(self.loop, req, out)
        self.last_step = time.monotonic()
        if out.transition is not None:  # first: the learner's work is on the critical path
            self.transition_msg = transition_to_msg(out.transition)
            self.transition_pub.publish(self.transition_msg)
            self.transition_sent = self.last_step
        if out.episode is not None:
            self.episode_pub.publish(episode_to_msg(out.episode))
        if out.evaluation is not None:
            e = out.evaluation
            self.evaluation_pub.publish(evaluation_to_msg(e))
            self.get_logger().info(f"evaluation at step {e.env_step} (policy v{e.policy_version}): return "
                                   f"{e.mean_return:.1f} +- {e.std_return:.1f} over {len(e.returns)} episodes")
        if out.transition is not None:
            if self.lockstep:
                return  # on_ack continues
            self.transition_msg = None
            self.maybe_checkpoint()
        self.next_request()

    def on_ack(self, msg: TrainerAck) -> None:
        pending = self.transition_msg
        if pending is None or msg.actor_id != self.actor_id or msg.seq != pending.seq:
            return  # a re-ack of an earlier transition, or another pair's
        self.transition_msg = None
        self.min_policy_version, self.update_step = msg.policy_version, msg.update_step
        self.maybe_checkpoint()
        self.next_request()

    def on_rate(self) -> None:
        if self.stored_action is not None:
            action, version = self.stored_action
            self.stored_action = None
            self.step(action, version)

    def on_status(self, msg: Status) -> None:
        """A learner still collecting its demonstrations queues our transition without acking it: hold the
        ack timeout (no re-send) while its Status says so, and for three status periods after the last."""
        if msg.state == topics.LEARNER_DEMOS_STATE:
            self.learner_busy_until = time.monotonic() + 3 * max(self.params["status_period"], 1.0)
            self.busy_learner = msg.node
        elif msg.node == self.busy_learner:  # it has its demonstrations now
            self.learner_busy_until = 0.0

    def on_tick(self) -> None:
        """Start once the peers are matched; re-send what was not answered in time."""
        now = time.monotonic()
        p = self.params
        if self.state == "waiting":
            if self.peers_ready():
                self.started = now
                self.get_logger().info("peers matched; stepping")
                self.next_request()
            return
        if self.request is not None and self.stored_action is None and now - self.obs_sent > p["action_timeout"]:
            self.obs_resends += 1
            self.counters.gaps += 1
            self.log_rejection("timeout", f"no action for request seq {self.request.seq} within "
                                          f"{p['action_timeout']} s; re-sending it ({self.obs_resends} re-sends)")
            self.obs_pub.publish(self.obs_msg)
            self.obs_sent = now
        if now < self.learner_busy_until:
            self.transition_sent = now  # the full timeout starts when the learner is ready
        elif self.transition_msg is not None and now - self.transition_sent > p["ack_timeout"]:
            self.transition_resends += 1
            self.counters.gaps += 1
            self.log_rejection("timeout", f"no ack for transition seq {self.transition_msg.seq} within "
                                          f"{p['ack_timeout']} s; re-sending it ({self.transition_resends} re-sends)")
            self.transition_pub.publish(self.transition_msg)
            self.transition_sent = now

    def on_done(self) -> None:
        if self.state == "done":
            return
        elapsed = time.monotonic() - self.started
        self.maybe_checkpoint(force=True)
        self.set_state("done")
        self.get_logger().info(f"done: {self.loop.env_step} steps in {elapsed:.1f} s; {self.obs_resends} "
                               f"observation and {self.transition_resends} transition re-sends")
        if self.params["exit_on_done"]:
            for pub in (self.transition_pub, self.evaluation_pub, self.episode_pub, self.status_pub):
                pub.wait_for_all_acked(Duration(seconds=5.0))  # reliable: every reader has everything
            self.finish(0)

    # ---- checkpoint / resume --------------------------------------------------------------------------
    def maybe_checkpoint(self, force: bool = False) -> None:
        """Same rule as the in-process trainer: between training steps, every checkpoint_interval steps."""
        if self.checkpoint_path is None or self.loop.evaluating:
            return
        if force or self.loop.env_step - self.last_checkpoint_step >= self.params.run.checkpoint_interval:
            state = {"loop": self.loop.state_dict(), "min_policy_version": self.min_policy_version}
            self.checkpoint_path.parent.mkdir(parents=True, exist_ok=True)
            tmp = self.checkpoint_path.with_name(self.checkpoint_path.name + ".tmp")
            tmp.write_text(json.dumps(state))
            os.replace(tmp, self.checkpoint_path)
            self.last_checkpoint_step = self.loop.env_step

    def restore(self, path: Path) -> None:
        try:
            state = json.loads(path.read_text())
            self.loop.load_state_dict(state["loop"])
            self.min_policy_version = int(state["min_policy_version"])
        except (OSError, ValueError, KeyError, TypeError) as e:
            raise ValueError(f"{path}: cannot resume the sim from it ({e!r})") from None
        self.last_checkpoint_step = self.loop.env_step
        self.get_logger().info(f"resumed from {path} at step {self.loop.env_step}")


def main(args: list[str] | None = None) -> int:
    return node_main(SimNode, args)


if __name__ == "__main__":
    sys.exit(main())
