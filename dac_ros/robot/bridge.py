"""The robot bridge's control step as a state machine, with the clock injected (docs/robot.md, "Timing").

At every tick of the control rate (`tick(now)`), the bridge assembles the observation o_k from the latest
messages. The step under way, (o_{k-1}, the command a_{k-1} that was sent), becomes a Transition with o_k, the
reward and the episode end, handed to the delivery protocol (`dac_ros.link.Sender`, free-running: the bridge is
one more sender, its log re-sent when the learner asks). Then o_k goes to the actor (`Step.request`). Its answer
(`on_action`) becomes the command at once, clipped and rate-limited; an answer later than `action.deadline`
(`poll(now)`, called a few times per period) is dropped and the hold command goes out instead (counted `late`),
and the transition records what was sent. The request and the transition carry the observation's stamp (the
oldest stamp among the messages it was assembled from) in their header.

Safety: an e-stop (`on_estop`), no message from the learner for `safety.learner_timeout` s, or no peers holds the
robot (the hold command, every tick) and pauses collection: the step under way is dropped (counted), and once
released a new episode begins (through the reset service, where there is one). An observation older than
`observation.max_age` skips the step (counted `stale`; the step under way is dropped, as its next observation is
unknown) and holds.

Episodes end by `episode.end_topic` (a std_msgs/Bool true received during the step) or `episode.termination`
(terminated), or `episode.max_steps` (truncated); with `episode.reset_service` the bridge holds, asks for the
reset (`Step.reset`) and starts the next episode with the first observation stamped after the answer. Evaluation
rounds (the run's schedule, `eval_interval`/`eval_episodes`) run on the robot at the next episode boundary:
deterministic actions, no transitions, the true return of each episode. The final one (every training step taken)
waits, the robot held, for the learner's position to name the policy version of its last update (`on_position`),
and asks the actor for that version, so that it measures the policy of the run's whole update budget.

Checkpoint (`checkpoint_dir`): `<checkpoint_dir>/bridge_<actor_id>.json` (JSON, written atomically every
`checkpoint_interval` transitions, at a stop and at the end) holds the counters and the sender's log and evaluations
the learner has not checkpointed. A bridge started with that file resumes: the seqs go on (never below the learner's
position of this actor, which after a SIGKILL is ahead of the checkpoint), the log is re-sent where the learner
lacks it, and a new episode begins (the one running at the stop is cut, as by a pause; an evaluation round under
way runs again)."""

from __future__ import annotations

import json
import math
import threading
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import gymnasium as gym
import numpy as np

from dac_ros.envs import DelayedReward
from dac_ros.files import write_json_atomic
from dac_ros.link import LOG_LIMIT, Sender
from dac_ros.link.store import transition_from_json, transition_to_json
from dac_ros.robot.assembly import Assembler, BridgeInputError
from dac_ros.robot.config import RobotConfig
from dac_ros.robot.safety import CommandLimiter
from dac_ros.run.evaluation import EpisodeRecord, EvaluationRecord, evaluation_due
from dac_ros.run.simloop import ActRequest
from dac_ros.types import Header, Transition, stamp_ns

FINAL_WAIT = "the final evaluation waits for the learner's last updates"
"""The pause before the final evaluation round until the learner names its last policy version (docs/robot.md)."""
LATENCIES_KEPT = 10_000
REQUESTS_KEPT = 64
"""Requests whose tick is kept, so that a late answer's latency is known too."""
REQUEST_BLOCK = 100_000
"""Request seqs reserved by each checkpoint: a restarted bridge numbers its requests from the end of the block, so
no request of a killed one (the actor caches its last answers by seq) has the seq of a new one."""
RESUME_WAIT = 3.0
"""Seconds a resumed bridge waits, once it hears the learner, for the learner's position of its actor (free-running
learners send it twice a second; one that holds nothing of this actor sends none) before it steps."""


class _Feed(gym.Env):
    """The environment under the project's DelayedReward wrapper: it returns the reward and ends it is given."""

    observation_space = gym.spaces.Box(0.0, 0.0, (0,))
    action_space = gym.spaces.Box(0.0, 0.0, (0,))

    def __init__(self):
        self.given = (0.0, False, False)

    def step(self, action):
        reward, terminated, truncated = self.given
        return np.zeros(0, np.float32), reward, terminated, truncated, {}

    def reset(self, **kwargs):
        return np.zeros(0, np.float32), {}


class RewardDelay:
    """The delayed reward of a run (dac_ros.envs.DelayedReward, the sim's own wrapper) over the robot's rewards."""

    def __init__(self, delay: int):
        self.feed = _Feed()
        self.wrapper = DelayedReward(self.feed, delay) if delay > 1 else None

    def reset(self) -> None:
        if self.wrapper is not None:
            self.wrapper.reset()

    def unpaid(self) -> float:
        """The reward of the window so far, not yet paid (an episode cut short: its importer pays it at the cut)."""
        return float(self.wrapper._accumulated) if self.wrapper is not None else 0.0

    def step(self, reward: float, terminated: bool, truncated: bool) -> float:
        if self.wrapper is None:
            return reward
        self.feed.given = (reward, terminated, truncated)
        return float(self.wrapper.step(None)[1])


@dataclass
class Step:
    """What the node does now."""

    command: np.ndarray | None = None
    """Publish this command (float64, one value per joint of action.joints)."""
    request: ActRequest | None = None
    """Publish this Observation to the actor."""
    publish: list[Transition] = field(default_factory=list)
    episode: EpisodeRecord | None = None
    evaluation: EvaluationRecord | None = None
    again: list[EvaluationRecord] = field(default_factory=list)
    """Evaluations of a restored checkpoint to publish again (the learner records each once)."""
    reset: bool = False
    """Call the reset service now."""
    done: bool = False
    """The run's steps are taken (and its final evaluation run)."""
    notes: list[tuple[str, bool]] = field(default_factory=list)
    """Lines for the log: (text, is a warning)."""

    def note(self, text: str, warning: bool = False) -> None:
        self.notes.append((text, warning))


@dataclass
class _Pending:
    request: ActRequest
    started: float
    deadline: float
    command: np.ndarray | None = None
    """What was sent for this step (the answer, limited; or the hold)."""
    version: int = 0


@dataclass
class BridgeStats:
    ticks: int = 0
    transitions: int = 0
    stale: int = 0
    """Steps skipped: the observation was older than max_age."""
    late: int = 0
    """Answers not in by the deadline: the hold went out."""
    late_answers: int = 0
    """Answers that came after their step was held (dropped)."""
    dropped: int = 0
    """Steps under way that were dropped (stale, e-stop, learner gone, a bad answer)."""
    held: int = 0
    """Ticks the robot was held while paused."""
    estops: int = 0
    resets: int = 0
    reset_failures: int = 0
    clipped: int = 0
    bad_answers: int = 0
    latencies: deque = field(default_factory=lambda: deque(maxlen=LATENCIES_KEPT))
    """Seconds from the request (its tick) to the command, per step answered within the deadline."""
    answers: deque = field(default_factory=lambda: deque(maxlen=LATENCIES_KEPT))
    """Seconds from the request (its tick) to the bridge's handling of its answer, for every answer, late ones
    included (the latency the deadline is set against)."""
    timing: deque = field(default_factory=lambda: deque(maxlen=LATENCIES_KEPT))
    """Per request, for a measurement (`DAC_ROBOT_TIMING`, docs/robot.md): [seq, tick, request published, answer
    handled (nan: none)], seconds on the bridge's clock."""

    def latency_line(self) -> str:
        if not self.answers:
            return "no answers"
        ms = np.asarray(self.answers) * 1e3
        return (
            f"answer latency {np.mean(ms):.1f} ms mean, {np.percentile(ms, 50):.1f} median, "
            f"{np.percentile(ms, 90):.1f} p90, {np.percentile(ms, 99):.1f} p99, {np.max(ms):.1f} max over "
            f"{len(ms)} answers ({len(self.latencies)} within the deadline)"
        )

    def line(self) -> str:
        return (
            f"{self.transitions} transitions in {self.ticks} ticks; {self.stale} stale skipped, {self.late} "
            f"late (held), {self.late_answers} late answers dropped, {self.dropped} steps dropped, {self.held} "
            f"ticks held, "
            f"{self.estops} e-stops, {self.resets} resets ({self.reset_failures} failed), {self.clipped} commands "
            f"clipped; {self.latency_line()}"
        )


class Bridge:
    """One robot's bridge. `now`: the clock of the stamps (seconds); the node calls `tick` at rate_hz and `poll`
    a few times per period, and hands every message to the `on_*` methods."""

    def __init__(
        self,
        cfg: RobotConfig,
        total_steps: int,
        warmup_steps: int = 0,
        reward_delay: int = 1,
        eval_interval: int = 0,
        eval_episodes: int = 0,
        actor_id: str = "robot0",
        algorithm: str = "",
        seed: int = 0,
        now: Callable[[], float] | None = None,
        checkpoint_dir: str = "",
        checkpoint_interval: int = 10_000,
        background: bool = False,
    ):
        import time

        self.cfg, self.total_steps, self.warmup_steps = cfg, total_steps, warmup_steps
        self.eval_interval, self.eval_episodes = eval_interval, eval_episodes
        self.actor_id, self.algorithm, self.seed = actor_id, algorithm, seed
        self.now = now or time.monotonic
        self.assembler = Assembler(cfg.observation)
        self.limiter = CommandLimiter(cfg.action, cfg.rate_hz)
        self.sender: Sender[Transition, EvaluationRecord] = Sender(False, self.now)
        self.delay = RewardDelay(cfg.reward.delay or reward_delay)
        self.stats = BridgeStats()
        self.phase = "waiting"
        """waiting (peers, first data), running, resetting, paused, done."""
        self.pause_reason = ""
        self.env_step = self.transition_seq = self.request_seq = self.episode_id = self.episode_step = 0
        self.episode_return = self.episode_delayed = 0.0
        self.current: _Pending | None = None
        self.estop = False
        self.learner_seen: float | None = None
        self.learner_done = False
        self.final_version = 0
        """The learner's policy version once it consumed the whole budget and ran every update that allows (its
        position names it); the final evaluation waits for it (0: not yet)."""
        self.reward_latest: tuple[float, float] | None = None
        """(value, received)."""
        self.end_latest: tuple[bool, float] | None = None
        self.reset_sent: float | None = None
        self.reset_done_at: float | None = None
        self.eval_queue: list[int] = []
        self.scheduled = -1
        self.eval_label: int | None = None
        """The running round's label (None: training episodes)."""
        self.eval_returns: list[float] = []
        self.eval_version = 0
        """The newest policy version that acted in the running round (late steps act with the hold, version 0)."""
        self.waiting_for = ""
        self.requests: dict[int, list] = {}
        """seq: its timing row (stats.timing), for the last REQUESTS_KEPT requests."""
        self.obs_stamp = 0.0
        """The stamp of the observation assembled at this tick (its oldest source's): the header of its request
        and of the transition from it."""
        self.learner_first: float | None = None
        self.begun = False
        """Collection has begun (the first tick with the peers and the learner there)."""
        self.checkpoint_interval = checkpoint_interval
        self.checkpoint_path = Path(checkpoint_dir) / f"bridge_{actor_id}.json" if checkpoint_dir else None
        self.last_checkpoint_step = 0
        self.request_limit = 0
        """The end of the request seqs the last checkpoint written reserved (REQUEST_BLOCK)."""
        self.background = background
        self.writer: threading.Thread | None = None
        self.write_failed = ""
        self.resumed = ""
        """The line for the log when resumed from a checkpoint ('' when not)."""
        if self.checkpoint_path is not None and self.checkpoint_path.exists():
            self.restore(self.checkpoint_path)

    # ---- inputs -------------------------------------------------------------------------------------------
    def on_joint_state(self, topic: str, names, position, velocity, effort, stamp: float) -> None:
        self.assembler.joint_state(topic, list(names), position, velocity, effort, stamp, self.now())

    def on_source(self, topic: str, values, stamp: float = 0.0) -> None:
        self.assembler.source(topic, values, stamp, self.now())

    def on_reward(self, value: float) -> None:
        self.reward_latest = (float(value), self.now())

    def on_end(self, value: bool) -> None:
        self.end_latest = (bool(value), self.now())

    def on_learner(self, done: bool = False) -> None:
        """A message from this run's learner (its Status or an ack): it is there. `done`: it finished the run."""
        self.learner_seen = self.now()
        if self.learner_first is None:
            self.learner_first = self.learner_seen
        self.learner_done = self.learner_done or done

    def on_position(self, env_step: int, policy_version: int) -> None:
        """The learner's position (an ack): with every transition of the budget consumed, a version > 0 names
        the policy of its last update, which the final evaluation uses."""
        if env_step >= self.total_steps and policy_version > 0 and not self.final_version:
            self.final_version = policy_version

    def awaiting_final_policy(self) -> bool:
        """Every training step is taken, an evaluation is left, and the learner has not yet named the policy
        version of its last update: the robot holds until it does."""
        return (
            self.env_step >= self.total_steps
            and (self.eval_label is not None or bool(self.eval_queue))
            and not self.final_version
        )

    @property
    def min_policy_version(self) -> int:
        """The version the actor must hold for the request now: the final evaluation's, else 0."""
        return self.final_version if self.env_step >= self.total_steps else 0

    def on_estop(self, engaged: bool) -> Step:
        out = Step()
        if engaged and not self.estop:
            self.estop = True
            self.stats.estops += 1
            self.drop("e-stop")
            out.command = self.limiter.hold()
            out.note("e-stop engaged: holding the robot, collection paused", warning=True)
        elif not engaged and self.estop:
            self.estop = False
            out.note("e-stop released: collection resumes with a new episode")
        return out

    def on_action(self, seq: int, action, policy_version: int) -> Step:
        """The actor's answer to request `seq`: the command now, or nothing (late, or not the step under way)."""
        out, cur = Step(), self.current
        row = self.requests.get(seq)
        if row is not None and math.isnan(row[3]):  # the first answer to this request
            row[3] = self.now()
            self.stats.answers.append(row[3] - row[1])
        if cur is None or cur.request.seq != seq:
            self.stats.late_answers += int(cur is None or seq < cur.request.seq)
            return out
        if cur.command is not None:
            self.stats.late_answers += 1
            return out
        now = self.now()
        if now > cur.deadline:
            return self.poll()
        try:
            cur.command = self.limiter.limit(np.asarray(action, np.float64))
        except ValueError as e:
            self.stats.bad_answers += 1
            cur.command = self.limiter.hold()
            out.note(f"answer to request {seq}: {e}; holding", warning=True)
        else:
            cur.version = int(policy_version)
            self.stats.latencies.append(now - cur.started)
        self.stats.clipped = self.limiter.clipped
        out.command = cur.command
        return out

    def on_reset_done(self, ok: bool, message: str = "") -> Step:
        out = Step()
        if self.phase != "resetting" or self.reset_sent is None:
            return out
        self.reset_sent = None
        if ok:
            self.reset_done_at = self.now()
            self.stats.resets += 1
        else:
            self.stats.reset_failures += 1
            out.note(f"reset service {self.cfg.episode.reset_service} refused: {message!r}; asking again", True)
            out.reset = self.ask_reset()
        return out

    # ---- the clock ----------------------------------------------------------------------------------------
    def poll(self) -> Step:
        """Between ticks: the hold for an answer not in by the deadline; a reset that took too long."""
        out, now, cur = Step(), self.now(), self.current
        if cur is not None and cur.command is None and now > cur.deadline:
            self.stats.late += 1
            cur.command, cur.version = self.limiter.hold(), 0
            out.command = cur.command
            if self.stats.late <= 10 or self.stats.late % 100 == 0:
                out.note(
                    f"no answer to request {cur.request.seq} within {self.cfg.action.deadline * 1e3:.0f} ms; "
                    f"holding ({self.stats.late} late)",
                    warning=True,
                )
        if (
            self.phase == "resetting"
            and self.reset_sent is not None
            and now - self.reset_sent > self.cfg.episode.reset_timeout
        ):
            self.stats.reset_failures += 1
            out.note(
                f"reset service {self.cfg.episode.reset_service}: no answer within "
                f"{self.cfg.episode.reset_timeout:g} s; asking again",
                warning=True,
            )
            out.reset = self.ask_reset()
        return out

    def paused_by(self, now: float, peers: bool) -> str:
        if self.estop:
            return "e-stop engaged"
        if not peers:
            return "waiting for the actor and the learner"
        if self.learner_seen is None:
            return "waiting for the learner"
        if now - self.learner_seen > self.cfg.safety.learner_timeout:
            return f"nothing from the learner for {now - self.learner_seen:.1f} s"
        if len(self.sender.log) >= LOG_LIMIT:
            return f"{len(self.sender.log)} transitions wait for the learner's checkpoint"
        if self.awaiting_final_policy():
            return FINAL_WAIT
        if (
            self.resumed
            and not self.begun
            and self.sender.learner_next is None
            and self.learner_first is not None
            and now - self.learner_first < RESUME_WAIT
        ):
            return "resuming: waiting for the learner's position of this actor"
        return ""

    def tick(self, peers: bool = True) -> Step:
        now = self.now()
        cur = self.current
        late = False
        if cur is not None and cur.command is None:  # no poll since the deadline: the robot kept its command
            late = True
            self.stats.late += 1
            cur.command, cur.version = self.limiter.last.copy(), 0
        out = self.poll()
        if late:
            out.command = self.limiter.hold()
        self.stats.ticks += 1
        if self.phase == "done":
            return out
        if self.learner_done:
            return self.finish(out, "the learner is done")
        reason = self.paused_by(now, peers)
        if reason:
            if self.phase != "paused" or reason != self.pause_reason:
                if self.phase in ("running", "resetting"):
                    out.note(f"{reason}: holding the robot, collection paused", warning=reason != FINAL_WAIT)
                self.pause_reason = reason
            self.drop(reason)
            self.phase = "paused"
            self.stats.held += 1
            out.command = self.limiter.hold()
            return out
        if not self.begun:
            self.begun = True
            if self.begin_run(out):
                return out
        if self.phase == "paused":
            out.note(f"resuming ({self.pause_reason} no more)")
            self.pause_reason = ""
            self.new_episode(out)
        if self.phase == "waiting":
            self.new_episode(out)
        if self.phase == "resetting":
            a = self.assembler.assemble()
            fresh = (
                self.reset_done_at is not None
                and a.obs is not None
                and a.stamp > self.reset_done_at
                and a.age(now) <= self.cfg.observation.max_age
            )
            if not fresh:
                out.command = self.limiter.hold()
                return out
            self.phase = "running"
        a = self.assembler.assemble()
        if a.obs is None:
            if self.waiting_for != a.missing:
                self.waiting_for = a.missing
                out.note(f"waiting for {a.missing}")
            out.command = self.limiter.hold()
            return out
        if a.age(now) > self.cfg.observation.max_age:
            self.stats.stale += 1
            if self.stats.stale <= 10 or self.stats.stale % 100 == 0:
                out.note(
                    f"observation {a.age(now) * 1e3:.0f} ms old (max_age {self.cfg.observation.max_age * 1e3:.0f} "
                    f"ms): step skipped ({self.stats.stale} stale)",
                    warning=True,
                )
            self.drop("stale")
            out.command = self.limiter.hold()
            return out
        self.obs_stamp = a.stamp
        if self.current is not None:
            if self.complete(self.current, a.obs, now, out):
                return out
        self.begin_step(a.obs, now, out)
        return out

    # ---- steps and episodes -------------------------------------------------------------------------------
    def drop(self, why: str) -> None:
        """The step under way is lost (`why`: stale, e-stop, ...); its episode goes on after a stale observation,
        and is cut short otherwise (new_episode)."""
        if self.current is not None:
            self.stats.dropped += 1
            self.current = None

    def begin_step(self, obs: np.ndarray, now: float, out: Step) -> None:
        if self.checkpoint_path is not None:  # reserve the next block of request seqs before this one runs out
            if self.request_seq >= self.request_limit:  # none reserved: durable before the request goes out
                self.write_checkpoint()
            elif self.request_seq >= self.request_limit - REQUEST_BLOCK // 2:
                self.write_checkpoint(background=True)
        evaluation = self.eval_label is not None
        req = ActRequest(
            self.request_seq,
            self.episode_id,
            self.episode_step,
            self.env_step,
            evaluation,
            not evaluation and self.env_step < self.warmup_steps,
            obs,
            Header(stamp_ns(self.obs_stamp)),
        )
        self.request_seq += 1
        self.current = _Pending(req, now, now + self.cfg.action.deadline)
        out.request = req
        row = [req.seq, now, float("nan"), float("nan")]
        self.stats.timing.append(row)
        self.requests[req.seq] = row
        if len(self.requests) > REQUESTS_KEPT:
            del self.requests[next(iter(self.requests))]

    def published(self, seq: int) -> None:
        """The node has published request `seq` (its timing row's third value)."""
        row = self.requests.get(seq)
        if row is not None:
            row[2] = self.now()

    def reward(self, obs: np.ndarray, action: np.ndarray, next_obs: np.ndarray) -> float:
        r = self.cfg.reward
        if r.function is not None:
            try:
                return float(r.function(obs, action, next_obs))
            except Exception as e:
                raise BridgeInputError(f"reward.function {r.function_name}: raised {type(e).__name__}: {e}") from None
        return self.reward_latest[0] if self.reward_latest is not None else 0.0

    def terminated(self, next_obs: np.ndarray, started: float) -> bool:
        e = self.cfg.episode
        if e.termination is not None:
            try:
                return bool(e.termination(next_obs))
            except Exception as ex:
                raise BridgeInputError(
                    f"episode.termination {e.termination_name}: raised {type(ex).__name__}: {ex}"
                ) from None
        return (
            bool(e.end_topic) and self.end_latest is not None and self.end_latest[0] and self.end_latest[1] >= started
        )

    def complete(self, cur: _Pending, next_obs: np.ndarray, now: float, out: Step) -> bool:
        """The step under way ends with `next_obs`. True: no next step now (a reset, the end)."""
        self.current = None
        assert cur.command is not None, "tick gives the step under way its command (the hold) before completing it"
        obs, action = cur.request.obs, cur.command.astype(np.float32)
        r = self.reward(obs, action, next_obs)
        terminated = self.terminated(next_obs, cur.started)
        self.episode_step += 1
        truncated = not terminated and self.episode_step >= self.cfg.episode.max_steps
        paid = self.delay.step(r, terminated, truncated)
        evaluation = cur.request.evaluation
        self.episode_return += r
        self.episode_delayed += paid
        if not evaluation:
            self.align(out)
            t = Transition(
                self.transition_seq,
                self.actor_id,
                self.episode_id,
                self.episode_step - 1,
                cur.version,
                self.cfg.task,
                obs,
                action,
                paid,
                r,
                next_obs,
                terminated,
                truncated,
                cur.request.header,
            )
            self.transition_seq += 1
            self.env_step += 1
            self.stats.transitions += 1
            if self.sender.add(t.seq, t):
                out.publish.append(t)
            if (
                evaluation_due(self.env_step, self.total_steps, self.eval_interval, self.eval_episodes)
                and self.env_step > self.scheduled
            ):
                self.scheduled = self.env_step
                self.eval_queue.append(self.env_step)
            self.maybe_checkpoint()
        budget = not evaluation and self.env_step >= self.total_steps
        if not (terminated or truncated or budget):
            return False
        if terminated or truncated:
            out.episode = EpisodeRecord(
                self.actor_id,
                self.episode_id,
                self.env_step,
                evaluation,
                cur.version,
                self.episode_return,
                self.episode_delayed,
                self.episode_step,
            )
        if evaluation:
            self.eval_version = max(self.eval_version, cur.version)
        if evaluation and (terminated or truncated):
            label = self.eval_label
            assert label is not None, "an evaluation step is begun only within a round (begin_step)"
            self.eval_returns.append(self.episode_return)
            if len(self.eval_returns) >= self.eval_episodes:
                out.evaluation = EvaluationRecord(
                    self.cfg.task,
                    self.algorithm,
                    self.seed,
                    label,
                    self.eval_version,
                    list(self.eval_returns),
                )
                self.sender.add_evaluation(label, out.evaluation)
                self.eval_label, self.eval_returns = None, []
        self.episode_id += 1
        self.episode_step = 0
        if self.env_step >= self.total_steps and self.eval_label is None and not self.eval_queue:
            self.finish(out, f"{self.env_step} steps taken")
            return True
        if self.eval_label is None and self.eval_queue:
            self.eval_label, self.eval_returns, self.eval_version = self.eval_queue.pop(0), [], 0
            out.note(f"evaluation round for step {self.eval_label}: {self.eval_episodes} episode(s) on the robot")
        if self.awaiting_final_policy():  # the next tick pauses (FINAL_WAIT); the round begins once it is named
            self.sender.finished()  # its last transition is sent: a lost tail is re-sent after TAIL_STALL
            out.command = self.limiter.hold()
            return True
        return self.new_episode(out, next_obs, now)

    def new_episode(self, out: Step, obs: np.ndarray | None = None, now: float = 0.0) -> bool:
        """The next episode: through the reset service, or (a continuing task) at once from `obs`. True: no step
        now."""
        if self.episode_step > 0:  # an episode cut short (a pause)
            self.episode_id += 1
        self.episode_step = 0
        self.episode_return = self.episode_delayed = 0.0
        self.delay.reset()
        if self.cfg.episode.reset_service:
            self.phase = "resetting"
            self.reset_done_at = None
            out.reset = self.ask_reset()
            out.command = self.limiter.hold()
            return True
        self.phase = "running"
        if obs is not None:
            self.begin_step(obs, now, out)
        return obs is not None

    def ask_reset(self) -> bool:
        self.reset_sent = self.now()
        return True

    def finish(self, out: Step, why: str) -> Step:
        self.drop("done")
        self.phase = "done"
        if self.checkpoint_path is not None and self.begun:
            self.write_checkpoint()
        out.done = True
        out.command = self.limiter.hold()
        out.note(f"done ({why}): holding the robot; {self.stats.line()}")
        return out

    # ---- checkpoint and resume ----------------------------------------------------------------------------
    def begin_run(self, out: Step) -> bool:
        """Collection begins. Resumed: the log is re-sent where the learner lacks it (as by a sim), the seqs catch
        up with the learner's position, and a run whose budget was taken ends at once (True: no step now)."""
        if not self.resumed:
            return False
        out.again, _ = self.sender.start()
        self.align(out)
        if self.env_step >= self.total_steps and self.eval_label is None and not self.eval_queue:
            self.finish(out, f"{self.env_step} steps taken before the restart")
            return True
        return False

    def align(self, out: Step) -> None:
        """No new transition is numbered below the learner's position of this actor: after a kill, the learner
        holds the transitions a killed bridge sent after its last checkpoint. The seqs (and the step count, which
        is the learner's count of this actor's transitions) go on from there."""
        ahead = self.sender.learner_next
        if ahead is None or ahead <= self.transition_seq:
            return
        first, skipped = self.transition_seq, ahead - self.transition_seq
        for step in range(self.env_step + 1, self.env_step + skipped + 1):
            if evaluation_due(step, self.total_steps, self.eval_interval, self.eval_episodes) and step > self.scheduled:
                self.scheduled = step
                self.eval_queue.append(step)
        self.transition_seq, self.env_step = ahead, self.env_step + skipped
        self.sender.head = max(self.sender.head, ahead)
        out.note(
            f"the learner holds seq {first}..{ahead - 1} of {self.actor_id} (sent after the checkpoint resumed "
            f"from); numbering on from seq {ahead}",
            warning=True,
        )

    def checkpoint_state(self) -> dict:
        """The counters a restart resumes from, and what the learner has not checkpointed. The running episode is
        not saved (a restart begins a new one); a running evaluation round goes first in the queue (run again). The
        log is the logged Transitions themselves (`_write` encodes them, in a thread for a background write)."""
        queue = ([self.eval_label] if self.eval_label is not None else []) + self.eval_queue
        return {
            "actor_id": self.actor_id,
            "task": self.cfg.task,
            "env_step": self.env_step,
            "transition_seq": self.transition_seq,
            "request_seq": self.request_seq,
            "request_limit": self.request_seq + REQUEST_BLOCK,
            "episode_id": self.episode_id + int(self.episode_step > 0),
            "scheduled": self.scheduled,
            "eval_queue": queue,
            "log": list(self.sender.log.values()),
            "evaluations": [e.row() for e in self.sender.eval_log.values()],
        }

    def write_checkpoint(self, background: bool = False) -> None:
        """The checkpoint now (after any write under way). `background` (with `self.background`): encoded and
        written by a thread, so the control loop does not stall (about 0.1 s per 10,000 logged transitions); a
        periodic write is skipped while the previous one is under way."""
        path = self.checkpoint_path
        if path is None:
            raise RuntimeError("Bridge.write_checkpoint: no checkpoint_dir")
        if self.write_failed:
            raise OSError(self.write_failed)
        if background and self.background:
            if self.writer is not None and self.writer.is_alive():
                return
            state = self.checkpoint_state()
            self.writer = threading.Thread(target=self._write, args=(path, state), name="bridge-checkpoint")
            self.writer.daemon = True
            self.writer.start()
        else:
            self.join_writer()
            self._write(path, self.checkpoint_state(), raise_error=True)
        self.last_checkpoint_step = self.env_step

    def _write(self, path: Path, state: dict, raise_error: bool = False) -> None:
        try:
            state["log"] = [transition_to_json(t) for t in state["log"]]
            write_json_atomic(path, state)
        except OSError as e:
            if raise_error:
                raise
            self.write_failed = f"{path}: the bridge's checkpoint could not be written ({e})"
            return
        self.request_limit = state["request_limit"]  # durable now

    def join_writer(self) -> None:
        if self.writer is not None:
            self.writer.join()
            self.writer = None
        if self.write_failed:
            raise OSError(self.write_failed)

    def maybe_checkpoint(self) -> None:
        """After a transition: every checkpoint_interval steps."""
        if self.checkpoint_path is not None and self.env_step - self.last_checkpoint_step >= self.checkpoint_interval:
            self.write_checkpoint(background=True)

    def restore(self, path: Path) -> None:
        """Resume from a checkpoint of `write_checkpoint` (ValueError naming the file when it cannot)."""
        try:
            state = json.loads(path.read_text())
            if state["actor_id"] != self.actor_id or state["task"] != self.cfg.task:
                raise ValueError(
                    f"the checkpoint of actor {state['actor_id']!r} on {state['task']}, this bridge is actor "
                    f"{self.actor_id!r} on {self.cfg.task}"
                )
            counters = {
                k: int(state[k])
                for k in ("env_step", "transition_seq", "request_seq", "request_limit", "episode_id", "scheduled")
            }
            if min(v for k, v in counters.items() if k != "scheduled") < 0:
                raise ValueError("a negative counter")
            queue = [int(x) for x in state["eval_queue"]]
            log = [transition_from_json(d) for d in state["log"]]
            evaluations = [EvaluationRecord.from_row(r) for r in state["evaluations"]]
        except (OSError, ValueError, KeyError, TypeError, AttributeError) as e:
            why = str(e) if type(e) is ValueError else repr(e)
            raise ValueError(f"{path}: cannot resume the robot bridge from it ({why})") from None
        self.env_step, self.transition_seq = counters["env_step"], counters["transition_seq"]
        self.request_seq = self.request_limit = counters["request_limit"]
        self.episode_id, self.scheduled = counters["episode_id"], counters["scheduled"]
        self.eval_queue = queue
        if self.eval_queue:  # the new episode is a boundary: a round due (or interrupted) runs now
            self.eval_label, self.eval_returns, self.eval_version = self.eval_queue.pop(0), [], 0
        for t in log:
            self.sender.log[t.seq] = t
        for record in evaluations:
            self.sender.add_evaluation(record.env_step, record)
        self.sender.head = self.transition_seq
        self.last_checkpoint_step = self.env_step
        self.resumed = (
            f"resumed from {path} at step {self.env_step} (seq {self.transition_seq} next, episode "
            f"{self.episode_id}; {len(log)} transition(s) and {len(evaluations)} evaluation(s) kept for the learner)"
        )

    def stop(self) -> str:
        """A stop (SIGINT/SIGTERM) before the end: a checkpoint, so a restart resumes; the line to log ('' when
        none: no checkpoint_dir, nothing collected yet, or the run is done and its checkpoint written)."""
        if self.checkpoint_path is None or not self.begun or self.phase == "done":
            return ""
        self.write_checkpoint()
        return f"stopped: checkpoint at step {self.env_step} in {self.checkpoint_path}"
