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
The delivery protocol (the log kept until the learner holds it durably, re-sends, the ack wait) is
`dac_ros.link.Sender`; this node moves its messages (docs/ros.md, "Faults and restarts").
A fleet: `-p pair:=i` (i > 0) gives the pair its own topics, actor id and seed; only pair 0 evaluates, at the
steps of the run's schedule its own or the learner's step count reaches first; every sim stops once the
learner's step budget is reached and ends with the learner (docs/ros.md, "A fleet").
"""

from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path

import numpy as np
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

from dac_ros.link import Batcher, Sender, chunks
from dac_ros.link.store import transition_from_json, transition_to_json
from dac_ros.ros import topics
from dac_ros.ros.checks import check_action
from dac_ros.ros.convert import (
    episode_to_msg,
    evaluation_to_msg,
    msg_to_evaluation,
    msg_to_transition,
    np32,
    request_to_msg,
    status_msg,
    transition_to_msg,
    transitions_to_batch,
)
from dac_ros.ros.node_main import DacNode
from dac_ros.ros.node_main import main as node_main
from dac_ros.run.evaluation import EvaluationRecord
from dac_ros.run.simloop import ActRequest, SimLoop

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
    def __init__(self):
        super().__init__("sim", SETTINGS)
        p, run = self.params, self.params.run
        self.lockstep = p["mode"] == "lockstep"
        self.pair = p["pair"]
        self.actor_id = topics.pair_actor_id(self.pair, p["actor_id"])
        self.evaluator = self.pair == 0  # one evaluation schedule per run: pair 0's sim runs it
        # every sim may take the whole budget (total_steps) itself; the learner's count ends a fleet's run
        self.loop = SimLoop(
            run.task,
            topics.pair_seed(run.seed, self.pair),
            run.reward_delay,
            run.total_steps,
            p.algo.warmup_steps,
            run.eval_interval,
            run.eval_episodes if self.evaluator else 0,
            actor_id=self.actor_id,
            algorithm=run.algorithm,
        )
        self.learner_steps = 0  # transitions the learner consumed, all pairs together (its acks and Status)
        self.min_policy_version = 1 if self.lockstep else 0  # lockstep: the learner's initial weights
        self.update_step = 0
        self.sender: Sender[Transition, EvaluationResult] = Sender(self.lockstep, time.monotonic)
        self.eval_snapshot: tuple[dict, int] | None = None  # (loop state, label) when the running round began
        self.checkpoint_path = Path(run.checkpoint_dir) / f"sim_{self.actor_id}.json" if run.checkpoint_dir else None
        self.last_checkpoint_step = 0
        if self.checkpoint_path is not None and self.checkpoint_path.exists():
            self.restore(self.checkpoint_path)
        self.sender.head = self.loop.transition_seq

        self.obs_topic, self.action_topic = (
            topics.pair_topic(t, self.pair) for t in (topics.OBSERVATION, topics.ACTION)
        )
        self.obs_pub = self.create_publisher(Observation, self.obs_topic, topics.STEP_QOS)
        self.transition_pub = self.create_publisher(Transition, topics.TRANSITIONS, topics.TRANSITIONS_QOS)
        # free-running: batches (lockstep: one Transition per message, each waiting for its ack)
        self.batch_pub = self.create_publisher(
            TransitionBatch, topics.TRANSITION_BATCHES, topics.TRANSITION_BATCHES_QOS
        )
        self.batcher: Batcher[Transition] = Batcher(time.monotonic)
        self.mirror = False  # free-running: a reader of single transitions only (a recorder) gets each one too
        self.episode_pub = self.create_publisher(EpisodeResult, topics.EPISODES, topics.RESULTS_QOS)
        self.evaluation_pub = self.create_publisher(EvaluationResult, topics.EVALUATIONS, topics.RESULTS_QOS)
        self.create_subscription(Action, self.action_topic, self.on_action, topics.STEP_QOS)
        # both modes: lockstep acks, and (free-running too) the learner's durable position and its nacks
        self.create_subscription(TrainerAck, topics.TRAINER_ACK, self.on_ack, topics.ACK_QOS)
        self.create_subscription(Status, topics.STATUS, self.on_status, topics.STATUS_SUB_QOS)
        self.busy_learner = ""  # lockstep: the learner collecting demonstrations (the sender holds its time-out)

        self.request: ActRequest | None = None  # waiting for its Action
        self.obs_msg: Observation | None = None
        self.obs_sent = 0.0
        self.stored_action: tuple[np.ndarray, int] | None = None  # free-running with rate_hz: next tick
        self.obs_resends = self.transition_resends = 0
        self.started = 0.0
        self.exit_held = False  # done, waiting for the learner before exiting (logged once)
        self.create_timer(0.01, self.on_tick)
        self.rate_timer = None
        if not self.lockstep and p["rate_hz"] > 0:
            self.rate_timer = self.create_timer(1.0 / p["rate_hz"], self.on_rate)
        self.set_state("waiting")
        self.get_logger().info(
            f"{p['mode']} mode, actor {self.actor_id!r}"
            + (
                f" (pair {self.pair}: {self.obs_topic}, {self.action_topic}, seed {self.loop.seed}, no evaluations)"
                if self.pair
                else ""
            )
            + f", {run.total_steps} steps from step {self.loop.env_step}; waiting for the actor "
            f"and the learner"
        )

    # ---- Status ---------------------------------------------------------------------------------------
    def status(self) -> Status:
        return status_msg(
            self.get_name(),
            self.state,
            self.counters,
            env_step=self.loop.env_step,
            update_step=self.update_step,
            policy_version=self.min_policy_version,
            run_id=self.run_id,
        )

    def step_state(self) -> str:
        if self.loop.done:
            return "done"
        if self.loop.evaluating:
            return "evaluating"
        if self.budget_reached:
            return topics.FINISHING_STATE
        return "warmup" if self.loop.env_step < self.loop.warmup_steps else "training"

    # ---- the step cycle -------------------------------------------------------------------------------
    def peers_ready(self) -> bool:
        """An actor and a learner are matched (free-running too: the first transitions must not go to nobody)."""
        actor = self.obs_pub.get_subscription_count() > 0 and self.count_publishers(self.action_topic) > 0
        readers = self.transition_pub.get_subscription_count() >= self.params["transition_readers"]
        if not self.lockstep:  # the learner's reader of batches too (it reads both topics)
            readers = readers and self.batch_pub.get_subscription_count() > 0
        learner = readers and self.count_publishers(topics.TRAINER_ACK) > 0
        return actor and learner

    def next_request(self) -> None:
        """Ask the actor for the next action, or finish (not while re-sending what a learner lacks)."""
        if self.sender.paused:
            return  # on_tick asks again
        if self.budget_reached and not self.loop.evaluating:
            return self.finish_run()
        req = self.loop.request()
        if req is None:  # this sim took the whole budget itself (a single pair)
            return self.on_done() if self.evaluator else self.finish_run()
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
        if out.transition is not None:  # first: the learner's work is on the critical path
            msg = transition_to_msg(out.transition)
            if self.sender.add(msg.seq, msg):
                self.send(msg)
            if self.loop.evaluating:
                self.snapshot_round()
        if out.episode is not None:
            self.episode_pub.publish(episode_to_msg(out.episode))
        if out.evaluation is not None:
            if self.loop.evaluating:  # the next scheduled round begins at once
                self.snapshot_round()
            e = out.evaluation
            self.sender.add_evaluation(e.env_step, evaluation_to_msg(e))
            self.evaluation_pub.publish(self.sender.eval_log[e.env_step])
            self.get_logger().info(
                f"evaluation at step {e.env_step} (policy v{e.policy_version}): return "
                f"{e.mean_return:.1f} +- {e.std_return:.1f} over {len(e.returns)} episodes"
            )
        if out.transition is not None:
            if self.sender.waiting:
                return  # lockstep: on_ack continues
            self.maybe_checkpoint()
        self.next_request()

    def send(self, msg: Transition) -> None:
        """Publish a new transition: lockstep alone, free-running into the current batch."""
        if self.lockstep:
            return self.transition_pub.publish(msg)
        if self.mirror:
            self.transition_pub.publish(msg)
        self.publish_batch(self.batcher.add(msg, end=msg.terminated or msg.truncated))

    def publish_batch(self, batch: list[Transition] | None) -> None:
        if batch:
            self.batch_pub.publish(transitions_to_batch(batch))

    def resend_batches(self, msgs: list[Transition]) -> None:
        """Free-running: logged transitions again (a re-send burst), in batches, in order."""
        for batch in chunks(msgs):
            self.publish_batch(batch)
            if self.mirror:
                for m in batch:
                    self.transition_pub.publish(m)

    def on_ack(self, msg: TrainerAck) -> None:
        """An ack (lockstep), a free-running learner's position, or a nack: the sender decides what follows."""
        if msg.actor_id != self.actor_id:
            return  # another pair's
        if msg.run_id != self.run_id:
            self.counters.received += 1
            return self.reject(
                "peer",
                f"ack of seq {msg.seq} from a learner of run {msg.run_id!r}, this sim serves run {self.run_id!r}",
            )
        done = self.state == "done"
        stepping = self.state not in ("done", topics.FINISHING_STATE) and not self.sender.paused
        out = self.sender.on_ack(
            msg.incarnation, msg.next_seq, msg.durable_seq, msg.durable_eval_step, msg.nack, done, stepping
        )
        if out.ignored:
            return  # from a learner that has since restarted, still in flight
        if out.restarted:
            self.get_logger().info(
                f"the learner restarted (incarnation {msg.incarnation}); it needs seq "
                f"{msg.next_seq} next, this sim is at {self.loop.transition_seq}"
            )
        for e in out.evaluations:  # the learner records each evaluation once
            self.evaluation_pub.publish(e)
        if self.lockstep:
            self.min_policy_version, self.update_step = msg.policy_version, msg.update_step
        self.heard_learner(msg.env_step)  # before the next request: a round it makes due comes first
        if out.note:
            (self.get_logger().warning if out.warning else self.get_logger().info)(out.note)
        if self.sender.replaying:
            self.batcher.clear()  # the re-send from the log sends these again, in order
        if out.resend is not None:
            self.transition_pub.publish(out.resend)
        if done:
            return self.maybe_exit()
        if out.step_on:
            self.maybe_checkpoint()
            if self.request is None and self.state != "done":
                self.next_request()

    # ---- the run's end and its evaluation schedule ----------------------------------------------------
    @property
    def budget_reached(self) -> bool:
        """The learner consumed the run's step budget (total_steps, all pairs together)."""
        return self.learner_steps >= self.params.run.total_steps

    def heard_learner(self, steps: int) -> None:
        """The learner's consumed count (an ack; free-running also its Status). The evaluating sim queues the
        rounds of the run's schedule it reaches (one schedule on the learner's count; in a single lockstep pair
        it equals the sim's own, which schedules the same rounds first)."""
        self.learner_steps = steps
        if self.evaluator:
            was = self.loop.evaluating
            if self.loop.schedule_until(steps) and not was:
                self.snapshot_round()
        if (
            not self.lockstep
            and self.budget_reached
            and self.request is None
            and self.stored_action is None
            and self.state not in ("waiting", "starting", "done")
            and not self.sender.replaying
        ):
            self.next_request()

    def finish_run(self) -> None:
        """No more training steps: the learner's budget is reached (or this sim took all of it). The evaluating
        sim is done (its last round ran); the others end with the learner, so no pair hangs or leaves early."""
        if self.evaluator or self.sender.learner_done:
            return self.on_done()
        if self.state != topics.FINISHING_STATE:
            self.publish_batch(self.batcher.flush())
            self.maybe_checkpoint(force=True)
            self.set_state(topics.FINISHING_STATE)
            self.get_logger().info(
                f"the learner's step budget is reached ({self.learner_steps} transitions); "
                f"this sim took {self.loop.env_step} steps and ends with the learner"
            )

    def snapshot_round(self) -> None:
        """An evaluation round begins: a stop during it resumes from here (and runs the round again)."""
        self.eval_snapshot = (self.loop.checkpoint_state(), self.loop.eval_step)

    def on_rate(self) -> None:
        if self.stored_action is not None:
            action, version = self.stored_action
            self.stored_action = None
            self.step(action, version)

    def on_status(self, msg: Status) -> None:
        """A learner still collecting its demonstrations queues our transition without acking it: hold the
        ack timeout (no re-send) while its Status says so, and for three status periods after the last. The
        learner's `done` ends this sim; free-running, its count also tells the budget and the schedule."""
        if msg.run_id != self.run_id:
            return
        if msg.incarnation > 0 and msg.incarnation >= self.sender.incarnation:  # a learner's
            resend = self.sender.learner_status(msg.incarnation, msg.state == "done", self.state == "done")
            if resend is not None:
                self.transition_pub.publish(resend)
            if msg.state == "done":
                if self.state not in ("waiting", "starting", "done"):
                    self.get_logger().info(f"the learner is done ({msg.env_step} transitions); sim stopping")
                    self.on_done()
                return self.maybe_exit()
            if not self.lockstep and self.state not in ("waiting", "starting", "done"):
                self.heard_learner(msg.env_step)
        if not self.lockstep:
            return
        if msg.state == topics.LEARNER_DEMOS_STATE:
            self.sender.hold_until = time.monotonic() + 3 * max(self.params["status_period"], 1.0)
            self.busy_learner = msg.node
        elif msg.node == self.busy_learner:  # it has its demonstrations now
            self.sender.hold_until = 0.0

    def on_tick(self) -> None:
        """Start once the peers are matched; re-send what was not answered in time."""
        now = time.monotonic()
        p = self.params
        if not self.lockstep:  # a reader of single transitions that reads no batches: a recorder, a probe
            self.mirror = self.transition_pub.get_subscription_count() > self.batch_pub.get_subscription_count()
        if self.state == "waiting":
            if self.peers_ready():
                self.started = now
                self.get_logger().info("peers matched; stepping")
                evaluations, first = self.sender.start()  # restored: what the learner may lack
                for e in evaluations:
                    self.evaluation_pub.publish(e)
                if self.sender.log:  # restored: ask the learner where it is with the oldest it may lack
                    self.set_state(self.step_state())
                    if first is not None:
                        self.transition_pub.publish(first)
                else:
                    self.next_request()
            return
        if not self.lockstep:
            self.publish_batch(self.batcher.due())
        if not self.lockstep and self.sender.paused:
            self.resend_batches(self.sender.burst())
            if self.request is None and self.stored_action is None and self.state != "done":
                self.next_request()
        if self.request is not None and self.stored_action is None and now - self.obs_sent > p["action_timeout"]:
            self.obs_resends += 1
            self.counters.gaps += 1
            self.log_rejection(
                "timeout",
                f"no action for request seq {self.request.seq} within "
                f"{p['action_timeout']} s; re-sending it ({self.obs_resends} re-sends)",
            )
            self.obs_pub.publish(self.obs_msg)
            self.obs_sent = now
        again = self.sender.timed_out(p["ack_timeout"])
        if again is not None:
            self.transition_resends += 1
            self.counters.gaps += 1
            self.log_rejection(
                "timeout",
                f"no ack for transition seq {again.seq} within "
                f"{p['ack_timeout']} s; re-sending it ({self.transition_resends} re-sends)",
            )
            self.transition_pub.publish(again)

    def on_done(self) -> None:
        if self.state == "done":
            return
        elapsed = time.monotonic() - self.started
        self.publish_batch(self.batcher.flush())
        self.maybe_checkpoint(force=True)
        self.set_state("done")
        self.sender.finished()
        self.get_logger().info(
            f"done: {self.loop.env_step} steps in {elapsed:.1f} s; {self.obs_resends} "
            f"observation and {self.transition_resends} transition re-sends"
        )
        self.maybe_exit()

    def maybe_exit(self) -> None:
        """A sim that is done exits once the learner holds everything it published durably (its log is empty)
        or says it is done: until then a restarted learner may still ask for what the log holds."""
        if self.state != "done" or not self.params["exit_on_done"] or self.finished:
            return
        if self.sender.holding:
            if not self.exit_held:
                self.exit_held = True
                self.get_logger().info(
                    f"keeping {len(self.sender.log)} transition(s) and {len(self.sender.eval_log)} "
                    f"evaluation(s) the learner has not checkpointed; exiting when it is done"
                )
            return
        self.wait_for_all_acked(
            [self.transition_pub, self.batch_pub, self.evaluation_pub, self.episode_pub, self.status_pub], 5.0
        )
        self.finish(0)

    # ---- checkpoint / resume --------------------------------------------------------------------------
    def maybe_checkpoint(self, force: bool = False) -> None:
        """Same rule as the in-process trainer: between training steps, every checkpoint_interval steps."""
        if self.checkpoint_path is None or self.loop.evaluating:
            return
        if force or self.loop.env_step - self.last_checkpoint_step >= self.params.run.checkpoint_interval:
            self.write_checkpoint(self.loop.checkpoint_state(), evaluating=False)

    def write_checkpoint(self, loop_state: dict, evaluating: int | bool) -> None:
        """The loop, the version to ask for, and the transitions and evaluations the learner has not yet
        checkpointed (JSON, written atomically); `evaluating`: the label of the round a stop interrupted."""
        state = {
            "loop": loop_state,
            "evaluating": evaluating,
            "min_policy_version": self.min_policy_version,
            "log": [transition_to_json(msg_to_transition(m)) for m in self.sender.log.values()],
            "evaluations": [msg_to_evaluation(e).row() for e in self.sender.eval_log.values()],
        }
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
            for d in state.get("log", []):
                t = transition_from_json(d)
                self.sender.log[t.seq] = transition_to_msg(t)
            for row in state.get("evaluations", []):
                e = EvaluationRecord.from_row(row)
                self.sender.add_evaluation(e.env_step, evaluation_to_msg(e))
        except (OSError, ValueError, KeyError, TypeError) as e:
            raise ValueError(f"{path}: cannot resume the sim from it ({e!r})") from None
        evaluating = state.get("evaluating")
        if evaluating:  # stopped during an evaluation round: run it again (True: a checkpoint without its label)
            label = self.loop.env_step if evaluating is True else int(evaluating)
            self.loop.scheduled_step = min(self.loop.scheduled_step, label - 1)
            self.loop.schedule_evaluation(label)
        self.last_checkpoint_step = self.loop.env_step
        self.get_logger().info(
            f"resumed from {path} at step {self.loop.env_step} ({len(self.sender.log)} "
            f"transition(s) and {len(self.sender.eval_log)} evaluation(s) kept for the learner)"
        )

    def close(self) -> None:
        """On a stop (SIGINT/SIGTERM) before the end: a final checkpoint (during an evaluation round, the state
        it began in), so a restart continues from here."""
        if self.checkpoint_path is not None and self.state not in ("done", "waiting", "starting"):
            if self.loop.evaluating:
                if self.eval_snapshot is not None:
                    self.write_checkpoint(*self.eval_snapshot)
            else:
                self.write_checkpoint(self.loop.checkpoint_state(), evaluating=False)
            self.get_logger().info(f"stopped: checkpoint at step {self.loop.env_step} in {self.checkpoint_path}")
        super().close()


def main(args: list[str] | None = None) -> int:
    return node_main(SimNode, args)


if __name__ == "__main__":
    sys.exit(main())
