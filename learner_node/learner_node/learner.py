"""The learner node: owns the TrainingCore (DAC or a baseline), validates every transition from
/dac/transitions, trains, and publishes versioned PolicyWeights on /dac/policy every W updates; in
lockstep mode a TrainerAck per transition once its K updates are done. Demonstrations come from a file
(`demos:=bag-or.npz`) or the /dac/demonstrations stream (complete on the player's end marker, on
`demo_count`, or after `demo_idle_timeout` s without a new one); DAC starts updating only once they are set.
Evaluation rows go to `results` (CSV), checkpoints to `checkpoint_dir`, resumed from there on start and
written on a stop (SIGINT/SIGTERM). A restarted learner (a new `incarnation`) asks each sim for what it
lacks (a nack with the seq it needs next); docs/ros.md, "Faults and restarts". A fleet of sim/actor pairs
feeds it on the shared topics (per-actor seqs); the run ends when it consumed total_steps from all of them
and recorded the final evaluation: it says `done`, and every sim and actor ends (docs/ros.md, "A fleet").

Usage (after `bash scripts/setup.sh && source scripts/env.sh`):
    ros2 run learner_node learner_node --ros-args -p task:=Hopper-v5 -p demos:=bags/hopper \
        -p results:=runs/hopper.csv -p checkpoint_dir:=runs/ckpt
"""

from __future__ import annotations

import sys
import threading
import time
from collections import deque
from pathlib import Path

import torch
from dac_msgs.msg import EvaluationResult, PolicyWeights, Status, TrainerAck, Transition

from dac_ros.core import CoreReport, TrainingCore
from dac_ros.envs import env_spec
from dac_ros.hooks import RunHooks
from dac_ros.ros import topics
from dac_ros.ros.checks import SEQ_WINDOW, DemoCollector, TransitionChecker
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
"""Free-running: seconds of the updates still allowed once the budget and the final evaluation are in."""
FREE_DONE_GRACE = 6.0
"""Free-running: seconds after the sim's 'done' (or the latest transition) before the learner stops short of
its budget; a done sim re-sends a lost tail after sim_node.sim.TAIL_STALL (2 s) of its position standing still."""
LOCKSTEP_DONE_GRACE = 10.0
"""Lockstep: seconds after the sim's 'done' before the learner stops without its last messages."""
AWAIT_TIMEOUT = 10.0
"""Seconds a nacked sim has to re-send the seq asked for; after that a later seq is accepted as a gap
(a sim that keeps no log of its transitions cannot re-send)."""
NACK_PERIOD = 1.0
"""Seconds between repeated nacks while waiting for a sim to re-send."""
FIRST_SEQS = 1000
"""Free-running: an actor first heard at a seq in 1..FIRST_SEQS-1 lost its first transitions (the sim's writer
matched this learner's reader before the reader matched the writer: DDS matching is not symmetric); the
learner asks for seq 0, which the sim keeps in its log. From a seq this far on, a sim joined mid-run."""
POSITION_EVERY = 100
"""Free-running: the learner's position goes to a pair's sim every this many of its transitions consumed (and
every tick): it moves the sim's re-send window (sim_node.sim.REPLAY_WINDOW) and lets it forget what is durable."""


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
        self.incarnation = time.time_ns() // 1_000_000
        self.consumed: dict[str, int] = {}  # last consumed (trained on, acked) seq per actor
        self.consumed_count: dict[str, int] = {}  # transitions consumed per actor by this incarnation
        self.first_consumed: dict[str, int] = {}  # the first seq this incarnation consumed per actor
        self.over_budget = 0  # transitions that came after the step budget was consumed (not trained on)
        self.collecting: list[float] = []  # monotonic times of the first consumed transition and of the budget
        self.last_join: tuple[float, int, str] | None = None  # (time, consumed before it, actor) of the latest
        # actor to send its first transition: the rate from there on is the whole fleet's
        self.durable: dict[str, int] = {}  # last seq per actor in the latest checkpoint
        self.durable_eval = -1  # latest evaluation step in the latest checkpoint
        self.contacted: set[str] = set()  # actors heard from since this incarnation started
        self.awaiting: dict[str, list] = {}  # actor -> [seq asked for, since, last nack]: re-send from there
        self.fit: threading.Thread | None = None  # the demonstration set-up (DAC: the RND fit), off the executor
        self.fit_error: BaseException | None = None
        self.wrong_demos: tuple[str, float] | None = None  # (task, when) of demonstrations of another task
        self.queue: deque[TransitionData] = deque()  # accepted, waiting for the demonstrations
        self.closed = False
        self.sim_done_at: float | None = None
        self.last_consumed_at = 0.0  # monotonic time of the latest consumed transition
        self.finished_at: float | None = None  # free-running: when the budget and the final evaluation were in
        self.waiting_logged = time.monotonic()
        self.started = time.monotonic()
        resumed = self.session.resume()
        if resumed is not None:
            _, extra = resumed
            self.consumed = {k: int(v) for k, v in extra.get("consumed", {}).items()}
            self.checker.last_seq = dict(self.consumed)  # accepted but queued ones were not saved
            self.durable = dict(self.consumed)
            self.durable_eval = max(self.session.evaluated_steps, default=-1)

        self.session.warm_up()  # compile=true: the compile now, before the executor spins (not at the first update)

        self.policy_pub = self.create_publisher(PolicyWeights, topics.POLICY, topics.POLICY_QOS)
        self.ack_pub = self.create_publisher(TrainerAck, topics.TRAINER_ACK, topics.ACK_QOS)

        self.collector: DemoCollector | None = None
        demos = self.session.demonstrations_file()
        if demos is not None:
            self.start_fit(demos, run.demos)
        elif not self.session.ready:
            demo_checker = TransitionChecker(run.task, spec.obs_dim, spec.act_dim, "demonstration",
                                             counters=self.counters)
            self.collector = DemoCollector(demo_checker, p["demo_count"], p["demo_idle_timeout"])
            self.create_subscription(Transition, topics.DEMONSTRATIONS, self.on_demonstration,
                                     topics.DEMONSTRATIONS_QOS)
            self.create_timer(0.1, self.check_demonstrations)
            self.get_logger().info(f"waiting for demonstrations on {topics.DEMONSTRATIONS}")

        self.create_subscription(Transition, topics.TRANSITIONS, self.on_transition, topics.TRANSITIONS_QOS)
        self.create_subscription(EvaluationResult, topics.EVALUATIONS, self.on_evaluation, topics.RESULTS_QOS)
        self.create_subscription(Status, topics.STATUS, self.on_status, topics.STATUS_SUB_QOS)
        if not self.lockstep:
            self.create_timer(0.001, self.train_slice)
        self.create_timer(0.5, self.on_tick)
        if self.ready:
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
        return self.fit is None and self.session.ready

    def train_state(self) -> str:
        if not self.ready:
            return topics.LEARNER_DEMOS_STATE
        return "warmup" if self.core.update_steps == 0 else "training"

    def status(self) -> Status:
        core = self.core
        demo_size = core.demo_size if self.collector is None or self.ready else len(self.collector.transitions)
        return status_msg(self.get_name(), self.state, self.counters, env_step=core.env_steps,
                          update_step=core.update_steps, policy_version=core.policy_version,
                          replay_size=len(core.algo.replay), demo_size=demo_size, run_id=self.run_id,
                          incarnation=self.incarnation)

    # ---- demonstrations -------------------------------------------------------------------------------
    def on_demonstration(self, msg: Transition) -> None:
        if self.ready:
            self.counters.received += 1
            return self.reject("duplicate", f"demonstration seq {msg.seq} from {msg.actor_id!r}: the demonstration "
                                            f"set is already complete ({self.core.demo_size} transitions)")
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
        if self.wrong_demos is not None and not c.transitions and (
                c.expected is not None or now - self.wrong_demos[1] > max(c.idle_timeout, 1.0)):
            # the stream is over (end marker, or idle) and brought only another task's: as from a file
            return self.fatal(f"{topics.DEMONSTRATIONS}: demonstrations of {self.wrong_demos[0]!r}, expected "
                              f"{self.params.run.task!r}")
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
        t = msg_to_transition(msg)
        if not self.in_sequence(t):
            self.counters.received += 1
            return
        verdict = self.checker.check(t)
        if not verdict.ok:
            self.log_rejection(verdict.kind, verdict.reason)
            if verdict.kind == "duplicate" and self.lockstep and t.seq <= self.consumed.get(t.actor_id, -1):
                self.ack(t)  # the sim re-sent it: its ack was lost or late
            return
        self.contacted.add(t.actor_id)
        if verdict.gap:
            self.get_logger().warning(verdict.reason)
        if not self.ready:
            self.queue.append(t)
            return
        self.consume(t)

    def in_sequence(self, t: TransitionData) -> bool:
        """Go-back-N after a restart: an actor this learner knows (from its checkpoint) whose first transition
        is not the one it needs next gets a nack naming it, and what the sim sends until that seq comes is
        dropped uncounted (the sim re-sends it all, in order). Free-running, the same for a live gap (the
        reader's queue overflowed) and for an actor first heard at a seq in 1..FIRST_SEQS-1 (its first
        transitions lost at the start): the sim re-sends from its log. False: drop `t`."""
        a, now = t.actor_id, time.monotonic()
        wait = self.awaiting.get(a)
        if wait is not None:
            if t.seq < wait[0]:
                return False  # sent before the sim saw the nack; it re-sends from wait[0]
            if t.seq > wait[0] and now - wait[1] < AWAIT_TIMEOUT:
                return False
            del self.awaiting[a]
            if t.seq > wait[0]:
                self.get_logger().warning(f"{a!r} did not re-send seq {wait[0]} within {AWAIT_TIMEOUT:g} s "
                                          f"(a sim without a log of its transitions?); accepting seq {t.seq}")
            return True
        last = self.checker.last_seq.get(a)
        if not self.lockstep and a in self.contacted and last is not None and last + 1 < t.seq <= last + SEQ_WINDOW:
            # free-running, live: the reader's queue overflowed (it keeps 1000); the sim re-sends from its log
            return self.ask_from(a, last + 1, now, self.get_logger().warning, f"{a!r} sends seq {t.seq}, seq(s) "
                                 f"{last + 1}..{t.seq - 1} did not arrive (the transition reader overflowed?); "
                                 f"asking for them again")
        if not self.lockstep and last is None and 0 < t.seq < FIRST_SEQS:
            return self.ask_from(a, 0, now, self.get_logger().warning, f"{a!r} sends seq {t.seq} first, seq(s) "
                                 f"0..{t.seq - 1} did not arrive (sent before this learner's reader matched?); "
                                 f"asking for them")
        if a in self.contacted or last is None or t.seq == last + 1 or abs(t.seq - last) > SEQ_WINDOW:
            return True
        return self.ask_from(a, last + 1, now, self.get_logger().info, f"{a!r} sends seq {t.seq}, this learner "
                             f"needs seq {last + 1} next (it resumed from its checkpoint); asking for it")

    def ask_from(self, actor_id: str, seq: int, now: float, log, message: str) -> bool:
        """Wait for `actor_id`'s sim to re-send from `seq` (a nack now, repeated by on_tick); False: drop the
        transition that showed the need."""
        self.awaiting[actor_id] = [seq, now, now]
        self.contacted.add(actor_id)
        log(message)
        self.ack_pub.publish(self.ack_for(actor_id, seq - 1, nack=True))
        return False

    def consume(self, t: TransitionData) -> None:
        """Train on one accepted transition (lockstep: its K updates, then the ack). Past the step budget
        (total_steps from all pairs together) a transition is not trained on; lockstep acks it with the count,
        which tells its sim that the budget is reached."""
        if self.core.env_steps >= self.params.run.total_steps:
            self.over_budget += 1
            if self.over_budget == 1:
                self.get_logger().info(f"step budget reached ({self.core.env_steps} transitions); later ones (first: "
                                       f"seq {t.seq} from {t.actor_id!r}) are not trained on")
            if self.lockstep:
                self.ack(t)
            return
        report = self.session.consume(t, self.lockstep)
        self.last_consumed_at = time.monotonic()
        self.consumed[t.actor_id] = t.seq
        self.consumed_count[t.actor_id] = self.consumed_count.get(t.actor_id, 0) + 1
        if t.actor_id not in self.first_consumed:
            self.first_consumed[t.actor_id] = t.seq
            self.last_join = (time.monotonic(), self.core.env_steps - 1, t.actor_id)
        if not self.collecting or self.core.env_steps == self.params.run.total_steps:
            self.collecting.append(time.monotonic())
        self.maybe_checkpoint()  # before the ack, which then tells the sim it may forget the transition
        if not self.lockstep and self.consumed_count[t.actor_id] % POSITION_EVERY == 0:
            self.ack(t)
        if self.lockstep:
            self.ack(t)  # first: the sim asks for the next action while the weights travel (the actor waits)
            self.report(report)
        self.check_done()

    def ack(self, t: TransitionData) -> None:
        self.ack_pub.publish(self.ack_for(t.actor_id, t.seq))

    def ack_for(self, actor_id: str, seq: int, nack: bool = False) -> TrainerAck:
        """The ack of `seq` (or, nack, the request to re-send from the seq this learner needs next), with the
        position the sim may forget its transitions and evaluations up to."""
        core = self.core
        if self.session.checkpoint_path is not None:
            durable, durable_eval = self.durable.get(actor_id, -1), self.durable_eval
        else:  # nothing to recover from after a restart: everything consumed is as good as durable
            durable, durable_eval = self.consumed.get(actor_id, -1), max(self.session.evaluated_steps, default=-1)
        wait = self.awaiting.get(actor_id)
        next_seq = wait[0] if wait is not None else self.checker.last_seq.get(actor_id, -1) + 1
        return ack_msg(actor_id, seq, core.env_steps, core.update_steps, core.policy_version, self.run_id,
                       self.incarnation, next_seq, durable, durable_eval, nack)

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

    def on_tick(self) -> None:
        """Report a wait for demonstrations; stop some seconds after the sim's 'done' (free-running; lockstep
        only if something never came)."""
        if not self.ready and self.collector is not None and time.monotonic() - self.waiting_logged > 10.0:
            self.waiting_logged = time.monotonic()
            self.get_logger().info(f"still waiting for demonstrations: {len(self.collector.transitions)} received, "
                                   f"{len(self.queue)} transitions queued")
        now = time.monotonic()
        for a, wait in self.awaiting.items():
            if now - wait[2] >= NACK_PERIOD:  # the nack was lost, or the sim started after it
                wait[2] = now
                self.ack_pub.publish(self.ack_for(a, self.checker.last_seq.get(a, 0), nack=True))
        if not self.lockstep and self.state != "done":  # free-running: the position, so sims forget what is durable
            for a, seq in self.consumed.items():
                if a not in self.awaiting:
                    self.ack_pub.publish(self.ack_for(a, seq))
        grace = FREE_DONE_GRACE if not self.lockstep else LOCKSTEP_DONE_GRACE
        if not self.lockstep:
            self.check_done()
        # the grace runs from the sim's done or the latest transition, whichever is later, and not while a sim is
        # asked to re-send (a restarted learner sees a done sim's latched Status, then gets its log)
        if (self.sim_done_at is not None and not self.awaiting
                and time.monotonic() - max(self.sim_done_at, self.last_consumed_at) > grace):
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
        """Done once the step budget is consumed and, with evaluations, the final one (at total_steps) is in:
        the run's end, for one pair or a fleet, in both modes (a sim's `done` ends it only after the grace of
        on_tick, when something never came)."""
        if self.state == "done" or not self.session.finished:
            return
        if not self.lockstep:  # free-running: the updates still allowed first (at most DONE_GRACE s)
            if self.finished_at is None:
                self.finished_at = time.monotonic()
            if (self.session.update_budget(self.params["replay_ratio"]) > 0
                    and time.monotonic() - self.finished_at < DONE_GRACE):
                return
        self.done()

    def done(self) -> None:
        if self.state == "done":
            return
        if self.session.checkpoint_path is not None:
            self.checkpoint()
        self.session.close()
        self.closed = True
        core = self.core
        self.set_state("done")
        per_actor = ", ".join(f"{a} {n} (seq {self.first_consumed[a]}..{self.consumed[a]})"
                              for a, n in sorted(self.consumed_count.items()))
        self.get_logger().info(f"done: {core.env_steps} transitions, {core.update_steps} updates, policy "
                               f"v{core.policy_version} in {time.monotonic() - self.started:.1f} s; "
                               f"{self.counters.rejected} rejected, {self.counters.gaps} missing; consumed per actor: "
                               f"{per_actor or 'none'}; {self.over_budget} past the budget")
        if len(self.collecting) == 2:
            n, seconds = sum(self.consumed_count.values()), self.collecting[1] - self.collecting[0]
            joined, before, actor = self.last_join
            after, window = core.env_steps - before - 1, self.collecting[1] - joined
            self.get_logger().info(f"collected {n} transitions in {seconds:.2f} s from the first to the last "
                                   f"({(n - 1) / max(seconds, 1e-9):.1f} steps/s); {after} in {window:.2f} s after "
                                   f"the last of {len(self.consumed_count)} actor(s) joined ({actor}, after {before})")
        if self.params["exit_on_done"]:
            self.finish(0)

    # ---- checkpoint / resume --------------------------------------------------------------------------
    def maybe_checkpoint(self) -> None:
        if self.session.checkpoint_due():
            self.checkpoint()

    def checkpoint(self) -> None:
        """The core at its consumed position (transitions accepted but queued are not in it: the sims
        re-send them)."""
        self.session.checkpoint(extra_state={"last_seq": dict(self.consumed), "consumed": dict(self.consumed)})
        self.durable = dict(self.consumed)
        self.durable_eval = max(self.session.evaluated_steps, default=-1)

    def close(self) -> None:
        """On a stop (SIGINT/SIGTERM) before the end: a final checkpoint at the consumed position, then the
        results and Rerun flushed; a restart with the same parameters continues from there."""
        if not self.closed:
            self.closed = True
            if self.state not in ("done", "error") and self.session.checkpoint_path is not None and self.ready:
                self.checkpoint()
                self.get_logger().info(f"stopped: checkpoint at {self.core.env_steps} transitions, "
                                       f"{self.core.update_steps} updates in {self.session.checkpoint_path}")
            self.session.close()
        super().close()


def main(args: list[str] | None = None) -> int:
    return node_main(LearnerNode, args)


if __name__ == "__main__":
    sys.exit(main())
