"""The sim side of a run as a small state machine, shared by the in-process trainer and the sim node.

    request() -> ActRequest   the observation an actor must answer (training or evaluation episode)
    feed(action) -> StepResult  steps the right environment; returns the transition (training steps),
                                the finished episode, the finished evaluation round

Training uses one environment instance with the delayed reward; evaluation (Section 5.1) runs the
deterministic policy on a separate instance, `eval_episodes` episodes every `eval_interval` steps,
each reset with its own fixed seed, and reports the true undelayed return."""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np

from dac_ros.envs import DelayedReward, EnvSpec, make_env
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

    def state_dict(self) -> dict:
        if self._pending is not None or self.eval_pending is not None:
            raise RuntimeError("SimLoop can be checkpointed between training steps only")
        base = self.env.unwrapped
        if not hasattr(base, "data") or not hasattr(base, "set_state"):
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
