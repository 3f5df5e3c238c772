"""The sim side of a run as a small state machine, shared by the in-process trainer and the sim node.

    request() -> ActRequest   the observation an actor must answer (training or evaluation episode)
    feed(action) -> StepResult  steps the right environment; returns the transition (training steps),
                                the finished episode, the finished evaluation round

Training uses one environment instance with the delayed reward; evaluation (Section 5.1) runs the
deterministic policy on a separate instance, `eval_episodes` episodes every `eval_interval` steps,
each reset with its own fixed seed, and reports the true undelayed return.

`SimRun` is the sim node's part of a distributed run around a SimLoop: the step cycle over an actor, the
delivery protocol's sender side (`dac_ros.link`), the run's end, the evaluation schedule on the learner's count
and the sim's checkpoint; the node only moves the messages it names (`SimWire`)."""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import gymnasium as gym
import numpy as np

from dac_ros.envs import DelayedReward, EnvSpec, make_env
from dac_ros.files import write_json_atomic
from dac_ros.link import Batcher, Sender, chunks
from dac_ros.link.store import transition_from_json, transition_to_json
from dac_ros.run.evaluation import EpisodeRecord, EvaluationRecord, evaluation_due
from dac_ros.types import NO_HEADER, Header, Transition


@dataclass
class ActRequest:
    seq: int
    episode_id: int
    step: int
    env_step: int
    evaluation: bool
    warmup: bool
    obs: np.ndarray
    header: Header = NO_HEADER
    """When obs was taken: the sim's simulated time, the robot's stamp (dac_msgs/Observation's header)."""


@dataclass
class StepResult:
    transition: Transition | None = None
    episode: EpisodeRecord | None = None
    evaluation: EvaluationRecord | None = None


class SimLoop:
    def __init__(
        self,
        task: str,
        seed: int = 0,
        reward_delay: int = 10,
        total_steps: int = 100_000,
        warmup_steps: int = 5000,
        eval_interval: int = 10_000,
        eval_episodes: int = 10,
        actor_id: str = "actor0",
        algorithm: str = "",
        env_kwargs: dict | None = None,
    ):
        self.task, self.seed, self.actor_id, self.algorithm = task, seed, actor_id, algorithm
        self.total_steps, self.warmup_steps = total_steps, warmup_steps
        self.eval_interval, self.eval_episodes = eval_interval, eval_episodes
        self.env = make_env(task, reward_delay, **(env_kwargs or {}))
        self.eval_env = make_env(task, reward_delay, **(env_kwargs or {}))
        self.spec = EnvSpec.of_env(self.env, task)
        self.dt = float(getattr(self.env.unwrapped, "dt", 0.0) or 0.0)
        """Simulated seconds per step (MuJoCo: frame_skip x the model's timestep): the clock of the stamps."""
        self.obs_dim, self.act_dim, self.action_low, self.action_high = self.spec.dims()
        self.env_step = 0
        self.transition_seq = 0
        self.request_seq = 0
        self.episode_id = 0
        self.episode_step = 0
        self.episode_return = 0.0
        self.episode_delayed = 0.0
        self.eval_round = 0
        self.eval_pending: list[float] | None = None  # returns of the running evaluation round
        self.eval_step = 0  # the env step the running round is labelled with (its row's env_step)
        self.eval_queue: list[int] = []  # labels of rounds scheduled after the running one
        self.evaluated_step = -1  # label of the latest finished round
        self.scheduled_step = -1  # label of the latest round begun or queued (rounds go in step order, once each)
        self.eval_obs: np.ndarray | None = None
        self.eval_episode_return = 0.0
        self.eval_episode_delayed = 0.0
        self.eval_episode_step = 0
        self.policy_version = 0
        obs, _ = self.env.reset(seed=seed)
        self.obs = np.asarray(obs, dtype=np.float32)
        self._pending: ActRequest | None = None

    @property
    def done(self) -> bool:
        return self.env_step >= self.total_steps and self.eval_pending is None

    @property
    def evaluating(self) -> bool:
        return self.eval_pending is not None

    def sim_time(self) -> Header:
        """The stamp of the training state s_t: the simulated time of the training steps so far (env_step x the
        env's dt; an evaluation round's requests carry the time at which the round runs); 0 without a dt."""
        return Header(int(round(self.env_step * self.dt * 1e9)))

    def request(self) -> ActRequest | None:
        """The next observation to act on (the same request again until it is fed); None when done."""
        if self._pending is not None:
            return self._pending
        if self.done:
            return None
        if self.eval_pending is not None:
            if self.eval_obs is None:
                k = self.eval_round * self.eval_episodes + len(self.eval_pending)
                obs, _ = self.eval_env.reset(seed=10_000_019 + 1_000 * self.seed + k)
                self.eval_obs = np.asarray(obs, dtype=np.float32)
                self.eval_episode_return = self.eval_episode_delayed = 0.0
                self.eval_episode_step = 0
            req = ActRequest(
                self.request_seq,
                self.episode_id,
                self.eval_episode_step,
                self.env_step,
                True,
                False,
                self.eval_obs,
                self.sim_time(),
            )
        else:
            req = ActRequest(
                self.request_seq,
                self.episode_id,
                self.episode_step,
                self.env_step,
                False,
                self.env_step < self.warmup_steps,
                self.obs,
                self.sim_time(),
            )
        self._pending = req
        return req

    def feed(self, action: np.ndarray, policy_version: int = 0) -> StepResult:
        """Step with `action` for the pending request; ValueError for a wrong shape or non-finite values."""
        req = self._pending
        if req is None:
            raise RuntimeError("feed() without a pending request()")
        action = np.asarray(action, dtype=np.float32).reshape(-1)
        if action.shape != (self.act_dim,) or not np.isfinite(action).all():
            raise ValueError(
                f"action for request {req.seq} has shape {action.shape} or non-finite values; "
                f"expected {self.act_dim} finite floats"
            )
        self._pending = None
        self.request_seq += 1
        return self._eval_step(action, policy_version) if req.evaluation else self._train_step(action, policy_version)

    def _train_step(self, action: np.ndarray, policy_version: int) -> StepResult:
        header = self.sim_time()
        next_obs, reward, terminated, truncated, info = self.env.step(action)
        next_obs = np.asarray(next_obs, dtype=np.float32)
        t = Transition(
            self.transition_seq,
            self.actor_id,
            self.episode_id,
            self.episode_step,
            policy_version,
            self.task,
            self.obs,
            action,
            float(reward),
            float(info["true_reward"]),
            next_obs,
            bool(terminated),
            bool(truncated),
            header,
        )
        self.transition_seq += 1
        self.env_step += 1
        self.episode_step += 1
        self.episode_return += float(info["true_reward"])
        self.episode_delayed += float(reward)
        result = StepResult(transition=t)
        if terminated or truncated:
            result.episode = EpisodeRecord(
                self.actor_id,
                self.episode_id,
                self.env_step,
                False,
                policy_version,
                self.episode_return,
                self.episode_delayed,
                self.episode_step,
            )
            self.episode_id += 1
            self.episode_step = 0
            self.episode_return = self.episode_delayed = 0.0
            obs, _ = self.env.reset()
            self.obs = np.asarray(obs, dtype=np.float32)
        else:
            self.obs = next_obs
        if evaluation_due(self.env_step, self.total_steps, self.eval_interval, self.eval_episodes):
            self.schedule_evaluation(self.env_step)
        return result

    # ---- the evaluation schedule ---------------------------------------------------------------------
    def schedule_evaluation(self, step: int) -> bool:
        """Queue the evaluation round labelled `step` (a step of the run's schedule, `evaluation_due`); it
        begins at once when no round runs. The loop schedules its own rounds at its own steps; a fleet's
        evaluating sim adds those the learner's step count reaches first (`schedule_until`). A step at or
        below one already scheduled is ignored (False): every step is evaluated once, in order."""
        if self.eval_episodes <= 0 or step <= self.scheduled_step:
            return False
        self.scheduled_step = step
        self.eval_queue.append(step)
        if self.eval_pending is None:
            self._begin_round()
        return True

    def schedule_until(self, step: int) -> list[int]:
        """Schedule every step of the run's evaluation schedule up to `step` (at most total_steps) not yet
        scheduled; the steps queued."""
        if self.eval_episodes <= 0:
            return []
        step = min(step, self.total_steps)
        due = []
        if self.eval_interval > 0:
            first = (self.scheduled_step // self.eval_interval + 1) * self.eval_interval
            due = list(range(max(first, self.eval_interval), step + 1, self.eval_interval))
        if step == self.total_steps and (not due or due[-1] != step):
            due.append(step)
        return [s for s in due if self.schedule_evaluation(s)]

    def _begin_round(self) -> None:
        self.eval_step = self.eval_queue.pop(0)
        self.eval_pending = []
        self.eval_obs = None

    def _eval_step(self, action: np.ndarray, policy_version: int) -> StepResult:
        next_obs, reward, terminated, truncated, info = self.eval_env.step(action)
        self.eval_episode_return += float(info["true_reward"])
        self.eval_episode_delayed += float(reward)
        self.eval_episode_step += 1
        self.policy_version = policy_version
        result = StepResult()
        if terminated or truncated:
            assert self.eval_pending is not None
            self.eval_pending.append(self.eval_episode_return)
            result.episode = EpisodeRecord(
                self.actor_id,
                -1,
                self.env_step,
                True,
                policy_version,
                self.eval_episode_return,
                self.eval_episode_delayed,
                self.eval_episode_step,
            )
            self.eval_obs = None
            if len(self.eval_pending) == self.eval_episodes:
                result.evaluation = EvaluationRecord(
                    self.task, self.algorithm, self.seed, self.eval_step, policy_version, list(self.eval_pending)
                )
                self.eval_pending = None
                self.eval_round += 1
                self.evaluated_step = self.eval_step
                if self.eval_queue:
                    self._begin_round()
        else:
            self.eval_obs = np.asarray(next_obs, dtype=np.float32)
        return result

    # ---- checkpointing (exact resume, also mid-episode) -------------------------------------------
    def checkpoint_state(self) -> dict:
        """`state_dict()` between training steps, also while a request waits for its action or an evaluation
        round has just begun (no evaluation step taken yet): both are left out, so the restored loop asks for
        the same request again, and the round is the caller's to schedule again."""
        if self.eval_pending or (self.eval_pending is not None and self.eval_obs is not None):
            raise RuntimeError("SimLoop.checkpoint_state: an evaluation round is under way")
        saved = self._pending, self.eval_pending
        self._pending, self.eval_pending = None, None
        try:
            return self.state_dict()
        finally:
            self._pending, self.eval_pending = saved

    @property
    def checkpointable(self) -> bool:
        """Whether the environment's state can be saved: a MuJoCo one (qpos/qvel; dac_ros.envs.checkpointable)."""
        base = self.env.unwrapped
        return hasattr(base, "data") and hasattr(base, "set_state")

    def state_dict(self) -> dict:
        if self._pending is not None or self.eval_pending is not None:
            raise RuntimeError("SimLoop can be checkpointed between training steps only")
        base: Any = self.env.unwrapped
        if not self.checkpointable:
            raise ValueError(f"{self.task}: only MuJoCo environments can be checkpointed (no qpos/qvel state)")
        limit = _find_wrapper(self.env, gym.wrappers.TimeLimit)
        return {
            "counters": [
                self.env_step,
                self.transition_seq,
                self.request_seq,
                self.episode_id,
                self.episode_step,
                self.eval_round,
            ],
            "returns": [self.episode_return, self.episode_delayed],
            "delay": [getattr(self.env, "_accumulated", 0.0), getattr(self.env, "_steps", 0)],
            "elapsed": getattr(limit, "_elapsed_steps", 0),
            "np_random": json.dumps(base.np_random.bit_generator.state),
            "qpos": base.data.qpos.tolist(),
            "qvel": base.data.qvel.tolist(),
            "time": float(base.data.time),
            "obs": self.obs.tolist(),
            "evaluated": self.evaluated_step,
        }

    def load_state_dict(self, s: dict) -> None:
        (self.env_step, self.transition_seq, self.request_seq, self.episode_id, self.episode_step, self.eval_round) = s[
            "counters"
        ]
        self.episode_return, self.episode_delayed = s["returns"]
        if isinstance(self.env, DelayedReward):  # (the one env with `_accumulated`: make_env's outer wrapper)
            self.env._accumulated, self.env._steps = s["delay"]
        limit = _find_wrapper(self.env, gym.wrappers.TimeLimit)
        if limit is not None:
            limit._elapsed_steps = s["elapsed"]
        base: Any = self.env.unwrapped  # a MuJoCo env (state_dict checks that it has data and set_state)
        base.np_random.bit_generator.state = json.loads(s["np_random"])
        base.set_state(np.asarray(s["qpos"]), np.asarray(s["qvel"]))
        base.data.time = s["time"]
        self.obs = np.asarray(s["obs"], dtype=np.float32)
        self._pending, self.eval_pending, self.eval_queue = None, None, []
        if "evaluated" in s:
            self.evaluated_step = int(s["evaluated"])
        else:  # a state from before the schedule was saved: the loop's own rounds up to its step were run
            done = self.eval_episodes > 0 and self.env_step >= self.total_steps
            interval = self.eval_interval if self.eval_episodes > 0 else 0
            self.evaluated_step = self.env_step if done else (self.env_step // interval * interval if interval else -1)
        self.scheduled_step = self.evaluated_step


def _find_wrapper(env: gym.Env, cls: type):
    while isinstance(env, gym.Wrapper):
        if isinstance(env, cls):
            return env
        env = env.env
    return None


# ---- the sim node's part of a distributed run -----------------------------------------------------------
FINISHING_STATE = "finishing"
"""The sim's state once the learner's step budget is reached (dac_ros.ros.topics.FINISHING_STATE)."""
LEARNER_DEMOS_STATE = "demonstrations"
"""A learner's state while it collects its demonstrations (dac_ros.ros.topics.LEARNER_DEMOS_STATE)."""
DUPLICATE = "duplicate"
"""`SimRun.match`: an answer to a re-sent Observation, already stepped."""


class SimWire(Protocol):
    """What a SimRun asks of its transport (the sim node publishes and logs; a test records)."""

    def peers_ready(self) -> bool:
        """An actor and a learner are matched (the run may start)."""
        ...

    def publish_observation(self, req: ActRequest, min_policy_version: int) -> None: ...

    def publish_transition(self, t: Transition) -> None:
        """One transition alone (lockstep, a re-send, a free-running mirror for a reader of singles)."""
        ...

    def publish_batch(self, ts: list[Transition]) -> None:
        """Free-running: transitions of this sim, in seq order, as one batch."""
        ...

    def publish_episode(self, e: EpisodeRecord) -> None: ...

    def publish_evaluation(self, e: EvaluationRecord) -> None: ...

    def log_step(self, loop: SimLoop, req: ActRequest | None, out: StepResult) -> None:
        """A request was fed (the run's Rerun recording)."""
        ...

    def set_state(self, state: str) -> None: ...

    def info(self, line: str) -> None: ...

    def warning(self, line: str) -> None: ...

    def timed_out(self, line: str) -> None:
        """A message re-sent after its time-out (counted as a gap)."""
        ...

    def exit(self) -> None:
        """The run is over for this sim: deliver what is published, then stop."""
        ...


class SimRun:
    """One sim's part of a run over the link: asks the actor for each action (re-asking after `action_timeout`),
    feeds the SimLoop, hands the transitions to the Sender (lockstep: one at a time, each waiting for its ack;
    free-running: in batches) and re-sends what the learner lacks; ends when the learner's step budget is reached
    (the evaluating sim once its last round ran, the others with the learner's done); queues the evaluation
    rounds the learner's count reaches; checkpoints every `checkpoint_interval` steps (JSON: the loop, the log
    the learner has not made durable, the round a stop interrupted). `paced`: free-running at a fixed rate, an
    action is kept until `rate_tick`. Every decision is in here, on an injected clock; the wire moves messages."""

    def __init__(
        self,
        loop: SimLoop,
        wire: SimWire,
        now: Callable[[], float],
        *,
        lockstep: bool,
        evaluator: bool = True,
        paced: bool = False,
        exit_on_done: bool = True,
        checkpoint_dir: str = "",
        checkpoint_interval: int = 10_000,
    ):
        self.loop, self.wire, self.now = loop, wire, now
        self.lockstep, self.evaluator, self.paced, self.exit_on_done = lockstep, evaluator, paced, exit_on_done
        self.state = "waiting"
        self.learner_steps = 0
        """Transitions the learner consumed, all pairs together (its acks and Status)."""
        self.min_policy_version = 1 if lockstep else 0  # lockstep: the learner's initial weights
        self.final_version = 0
        """Free-running: the learner's policy version once it consumed the whole budget and ran every update that
        allows (an ack names it); the final evaluation waits for it (0: not yet)."""
        self.final_wait_logged = False
        self.update_step = 0
        self.sender: Sender[Transition, EvaluationRecord] = Sender(lockstep, now)
        self.batcher: Batcher[Transition] = Batcher(now)
        self.mirror = False
        """Free-running: a reader of single transitions only (a recorder) gets each one too (the wire sets it)."""
        self.eval_snapshot: tuple[dict, int] | None = None  # (loop state, label) when the running round began
        self.busy_learner = ""  # lockstep: the learner collecting demonstrations (the sender holds its time-out)
        self.request: ActRequest | None = None  # waiting for its Action
        self.obs_sent = 0.0
        self.stored_action: tuple[np.ndarray, int] | None = None  # paced: stepped on the next rate tick
        self.obs_resends = self.transition_resends = 0
        self.started = 0.0
        self.exit_held = False  # done, waiting for the learner before exiting (logged once)
        self.exited = False
        self.checkpoint_interval = checkpoint_interval
        if checkpoint_dir and not loop.checkpointable:
            raise ValueError(
                f"checkpoint_dir:={checkpoint_dir}: task {loop.task} is not a MuJoCo environment (no qpos/qvel "
                f"state), so the sim cannot be checkpointed; leave checkpoint_dir empty"
            )
        self.checkpoint_path = Path(checkpoint_dir) / f"sim_{loop.actor_id}.json" if checkpoint_dir else None
        self.last_checkpoint_step = 0
        if self.checkpoint_path is not None and self.checkpoint_path.exists():
            self.restore(self.checkpoint_path)
        self.sender.head = loop.transition_seq

    def _set_state(self, state: str) -> None:
        self.state = state
        self.wire.set_state(state)

    def step_state(self) -> str:
        if self.loop.done:
            return "done"
        if self.loop.evaluating:
            return "evaluating"
        if self.budget_reached:
            return FINISHING_STATE
        return "warmup" if self.loop.env_step < self.loop.warmup_steps else "training"

    @property
    def budget_reached(self) -> bool:
        """The learner consumed the run's step budget (total_steps, all pairs together)."""
        return self.learner_steps >= self.loop.total_steps

    # ---- the step cycle -------------------------------------------------------------------------------
    def next_request(self) -> None:
        """Ask the actor for the next action, or finish (not while re-sending what a learner lacks)."""
        if self.sender.paused:
            return  # tick() asks again
        if self.budget_reached and not self.loop.evaluating:
            return self.finish_run()
        if self.awaiting_final_policy():
            if not self.final_wait_logged:
                self.final_wait_logged = True
                self.sender.finished()  # its last transition is sent: a lost tail is re-sent after TAIL_STALL
                self.wire.info("the final evaluation waits for the learner's last updates (its position names them)")
            return  # ack() asks again
        req = self.loop.request()
        if req is None:  # this sim took the whole budget itself (a single pair)
            return self.on_done() if self.evaluator else self.finish_run()
        self.request = req
        self.wire.publish_observation(req, self.min_policy_version)
        self.obs_sent = self.now()
        self._set_state(self.step_state())

    def awaiting_final_policy(self) -> bool:
        """Free-running, the evaluating sim: no training step is left for it (the learner's budget is reached, or
        it took the whole budget itself), an evaluation is left, and the learner has not yet named the policy
        version of its last update (docs/ros.md, "The final evaluation")."""
        return (
            not self.lockstep
            and self.evaluator
            and not self.final_version
            and (self.budget_reached or self.loop.env_step >= self.loop.total_steps)
            and (self.loop.evaluating or bool(self.loop.eval_queue))
        )

    def match(self, seq: int, episode_id: int) -> str:
        """An Action's seq and episode against the pending request: '' (its answer: `act` on it), DUPLICATE, or
        why it is refused."""
        req = self.request
        if req is None or seq < req.seq:
            return DUPLICATE
        if seq != req.seq:
            return f"no such request (pending seq {req.seq})"
        if episode_id != req.episode_id:
            return f"episode {episode_id}, the request is episode {req.episode_id}"
        return ""

    def act(self, action: np.ndarray, policy_version: int) -> None:
        """The pending request's action (checked by the node): stepped now, or paced on the next rate tick."""
        if self.paced:
            self.stored_action = (action, policy_version)
        else:
            self.step(action, policy_version)

    def rate_tick(self) -> None:
        if self.stored_action is not None:
            action, version = self.stored_action
            self.stored_action = None
            self.step(action, version)

    def step(self, action: np.ndarray, policy_version: int) -> None:
        req, self.request = self.request, None
        out = self.loop.feed(action, policy_version)
        self.wire.log_step(self.loop, req, out)
        if out.transition is not None:  # first: the learner's work is on the critical path
            t = out.transition
            if self.sender.add(t.seq, t):
                self.send(t)
            if self.loop.evaluating:
                self.snapshot_round()
        if out.episode is not None:
            self.wire.publish_episode(out.episode)
        if out.evaluation is not None:
            if self.loop.evaluating:  # the next scheduled round begins at once
                self.snapshot_round()
            e = out.evaluation
            self.sender.add_evaluation(e.env_step, e)
            self.wire.publish_evaluation(e)
            self.wire.info(
                f"evaluation at step {e.env_step} (policy v{e.policy_version}): return "
                f"{e.mean_return:.1f} +- {e.std_return:.1f} over {len(e.returns)} episodes"
            )
        if out.transition is not None:
            if self.sender.waiting:
                return  # lockstep: ack() continues
            self.maybe_checkpoint()
        self.next_request()

    def send(self, t: Transition) -> None:
        """Publish a new transition: lockstep alone, free-running into the current batch."""
        if self.lockstep:
            return self.wire.publish_transition(t)
        if self.mirror:
            self.wire.publish_transition(t)
        self.publish_batch(self.batcher.add(t, end=t.terminated or t.truncated))

    def publish_batch(self, batch: list[Transition] | None) -> None:
        if batch:
            self.wire.publish_batch(batch)

    def resend_batches(self, ts: list[Transition]) -> None:
        """Free-running: logged transitions again (a re-send burst), in batches, in order."""
        for batch in chunks(ts):
            self.publish_batch(batch)
            if self.mirror:
                for t in batch:
                    self.wire.publish_transition(t)

    # ---- the learner ----------------------------------------------------------------------------------
    def ack(
        self,
        incarnation: int,
        next_seq: int,
        durable_seq: int,
        durable_eval_step: int,
        nack: bool,
        env_step: int,
        policy_version: int,
        update_step: int,
    ) -> None:
        """An ack of this sim's actor from this run's learner (lockstep), a free-running learner's position, or a
        nack: the sender decides what follows."""
        done = self.state == "done"
        sent_all = done or self.awaiting_final_policy()  # no new transition will show a restarted learner a gap
        stepping = not sent_all and self.state != FINISHING_STATE and not self.sender.paused
        out = self.sender.on_ack(incarnation, next_seq, durable_seq, durable_eval_step, nack, sent_all, stepping)
        if out.ignored:
            return  # from a learner that has since restarted, still in flight
        if out.restarted:
            self.wire.info(
                f"the learner restarted (incarnation {incarnation}); it needs seq "
                f"{next_seq} next, this sim is at {self.loop.transition_seq}"
            )
        for e in out.evaluations:  # the learner records each evaluation once
            self.wire.publish_evaluation(e)
        if self.lockstep:
            self.min_policy_version, self.update_step = policy_version, update_step
        elif env_step >= self.loop.total_steps and policy_version > 0 and not self.final_version:
            self.final_version = self.min_policy_version = policy_version  # the actor holds the rest for it
            if self.evaluator:
                self.wire.info(
                    f"the learner ran its last updates (policy v{policy_version}); the final evaluation uses it"
                )
        self.heard_learner(env_step)  # before the next request: a round it makes due comes first
        if out.note:
            (self.wire.warning if out.warning else self.wire.info)(out.note)
        if self.sender.replaying:
            self.batcher.clear()  # the re-send from the log sends these again, in order
        if out.resend is not None:
            self.wire.publish_transition(out.resend)
        if done:
            return self.maybe_exit()
        if out.step_on:
            self.maybe_checkpoint()
            if self.request is None and self.state != "done":
                self.next_request()

    def learner_status(self, node: str, state: str, incarnation: int, env_step: int, status_period: float) -> None:
        """A Status of this run (`incarnation` > 0: a learner's). A learner still collecting its demonstrations
        queues our transition without acking it: hold the ack timeout (no re-send) while its Status says so, and
        for three status periods after the last. The learner's `done` ends this sim; free-running, its count
        also tells the budget and the schedule."""
        if incarnation > 0 and incarnation >= self.sender.incarnation:  # a learner's
            resend = self.sender.learner_status(incarnation, state == "done", self.state == "done")
            if resend is not None:
                self.wire.publish_transition(resend)
            if state == "done":
                if self.state not in ("waiting", "starting", "done"):
                    self.wire.info(f"the learner is done ({env_step} transitions); sim stopping")
                    self.on_done()
                return self.maybe_exit()
            if not self.lockstep and self.state not in ("waiting", "starting", "done"):
                self.heard_learner(env_step)
        if not self.lockstep:
            return
        if state == LEARNER_DEMOS_STATE:
            self.sender.hold_until = self.now() + 3 * max(status_period, 1.0)
            self.busy_learner = node
        elif node == self.busy_learner:  # it has its demonstrations now
            self.sender.hold_until = 0.0

    # ---- the run's end and its evaluation schedule ----------------------------------------------------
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
        if self.state != FINISHING_STATE:
            self.publish_batch(self.batcher.flush())
            self.maybe_checkpoint(force=True)
            self._set_state(FINISHING_STATE)
            self.wire.info(
                f"the learner's step budget is reached ({self.learner_steps} transitions); "
                f"this sim took {self.loop.env_step} steps and ends with the learner"
            )

    def snapshot_round(self) -> None:
        """An evaluation round begins: a stop during it resumes from here (and runs the round again). Without a
        checkpoint folder there is nothing to resume, and no snapshot is taken."""
        if self.checkpoint_path is None:
            return
        self.eval_snapshot = (self.loop.checkpoint_state(), self.loop.eval_step)

    def tick(self, action_timeout: float, ack_timeout: float) -> None:
        """The 10 ms tick: start once the peers are matched; flush a due batch; re-send what was not answered in
        time."""
        now = self.now()
        if self.state == "waiting":
            if self.wire.peers_ready():
                self.started = now
                self.wire.info("peers matched; stepping")
                evaluations, first = self.sender.start()  # restored: what the learner may lack
                for e in evaluations:
                    self.wire.publish_evaluation(e)
                if self.sender.log:  # restored: ask the learner where it is with the oldest it may lack
                    self._set_state(self.step_state())
                    if first is not None:
                        self.wire.publish_transition(first)
                else:
                    self.next_request()
            return
        if not self.lockstep:
            self.publish_batch(self.batcher.due())
        if not self.lockstep and self.sender.paused:
            self.resend_batches(self.sender.burst())
            if self.request is None and self.stored_action is None and self.state != "done":
                self.next_request()
        if self.request is not None and self.stored_action is None and now - self.obs_sent > action_timeout:
            self.obs_resends += 1
            self.wire.timed_out(
                f"no action for request seq {self.request.seq} within "
                f"{action_timeout} s; re-sending it ({self.obs_resends} re-sends)"
            )
            self.wire.publish_observation(self.request, self.min_policy_version)
            self.obs_sent = now
        again = self.sender.timed_out(ack_timeout)
        if again is not None:
            self.transition_resends += 1
            self.wire.timed_out(
                f"no ack for transition seq {again.seq} within "
                f"{ack_timeout} s; re-sending it ({self.transition_resends} re-sends)"
            )
            self.wire.publish_transition(again)

    def on_done(self) -> None:
        if self.state == "done":
            return
        elapsed = self.now() - self.started
        self.publish_batch(self.batcher.flush())
        self.maybe_checkpoint(force=True)
        self._set_state("done")
        self.sender.finished()
        self.wire.info(
            f"done: {self.loop.env_step} steps in {elapsed:.1f} s; {self.obs_resends} "
            f"observation and {self.transition_resends} transition re-sends"
        )
        self.maybe_exit()

    def maybe_exit(self) -> None:
        """A sim that is done exits once the learner holds everything it published durably (its log is empty)
        or says it is done: until then a restarted learner may still ask for what the log holds."""
        if self.state != "done" or not self.exit_on_done or self.exited:
            return
        if self.sender.holding:
            if not self.exit_held:
                self.exit_held = True
                self.wire.info(
                    f"keeping {len(self.sender.log)} transition(s) and {len(self.sender.eval_log)} "
                    f"evaluation(s) the learner has not checkpointed; exiting when it is done"
                )
            return
        self.exited = True
        self.wire.exit()

    # ---- checkpoint / resume --------------------------------------------------------------------------
    def maybe_checkpoint(self, force: bool = False) -> None:
        """Same rule as the in-process trainer: between training steps, every checkpoint_interval steps."""
        if self.checkpoint_path is None or self.loop.evaluating:
            return
        if force or self.loop.env_step - self.last_checkpoint_step >= self.checkpoint_interval:
            self.write_checkpoint(self.loop.checkpoint_state(), evaluating=False)

    def write_checkpoint(self, loop_state: dict, evaluating: int | bool) -> None:
        """The loop, the version to ask for, and the transitions and evaluations the learner has not yet
        checkpointed (JSON, written atomically); `evaluating`: the label of the round a stop interrupted."""
        path = self.checkpoint_path
        if path is None:
            raise RuntimeError("SimRun.write_checkpoint: the run has no checkpoint folder")
        state = {
            "loop": loop_state,
            "evaluating": evaluating,
            "min_policy_version": self.min_policy_version,
            "log": [transition_to_json(t) for t in self.sender.log.values()],
            "evaluations": [e.row() for e in self.sender.eval_log.values()],
        }
        write_json_atomic(path, state)
        self.last_checkpoint_step = self.loop.env_step

    def restore(self, path: Path) -> None:
        """Resume from a checkpoint of `write_checkpoint` (ValueError naming the file when it cannot)."""
        try:
            state = json.loads(path.read_text())
            self.loop.load_state_dict(state["loop"])
            self.min_policy_version = int(state["min_policy_version"])
            for d in state.get("log", []):
                t = transition_from_json(d)
                self.sender.log[t.seq] = t
            for row in state.get("evaluations", []):
                e = EvaluationRecord.from_row(row)
                self.sender.add_evaluation(e.env_step, e)
        except (OSError, ValueError, KeyError, TypeError) as e:
            raise ValueError(f"{path}: cannot resume the sim from it ({e!r})") from None
        evaluating = state.get("evaluating")
        if evaluating:  # stopped during an evaluation round: run it again (True: a checkpoint without its label)
            label = self.loop.env_step if evaluating is True else int(evaluating)
            self.loop.scheduled_step = min(self.loop.scheduled_step, label - 1)
            self.loop.schedule_evaluation(label)
        self.last_checkpoint_step = self.loop.env_step
        self.wire.info(
            f"resumed from {path} at step {self.loop.env_step} ({len(self.sender.log)} "
            f"transition(s) and {len(self.sender.eval_log)} evaluation(s) kept for the learner)"
        )

    def stop(self) -> str:
        """A stop (SIGINT/SIGTERM) before the end: a final checkpoint (during an evaluation round, the state it
        began in), so a restart continues from here; the line to log ('' when none is written)."""
        if self.checkpoint_path is None or self.state in ("done", "waiting", "starting"):
            return ""
        if self.loop.evaluating:
            if self.eval_snapshot is not None:
                self.write_checkpoint(*self.eval_snapshot)
        else:
            self.write_checkpoint(self.loop.checkpoint_state(), evaluating=False)
        return f"stopped: checkpoint at step {self.loop.env_step} in {self.checkpoint_path}"
