"""The learner node's decisions (dac_ros.run.learnerrun.LearnerRun) without DDS: a real RunSession (SAC or DAC,
small nets), a wire that records what the node would publish, an injected clock. Each test drives the run as the
learner node does: transitions and batches to transition/batch, demonstrations to demonstration, evaluation rows
to evaluation, other nodes' Status to peer_status, the timers to tick, train_slice, check_demonstrations and
check_fit."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
from fakes import FakeClock, RecordingWire

from dac_ros.config import RunConfig
from dac_ros.link import LOCKSTEP_DONE_GRACE, NACK_PERIOD, Ack
from dac_ros.run.evaluation import EvaluationRecord, append_csv, read_csv
from dac_ros.run.learnerrun import DEMONSTRATIONS, DEMOS_DONE_STATE, TICK_PERIOD, LearnerRun, learner_session
from dac_ros.run.simloop import LEARNER_DEMOS_STATE
from dac_ros.types import TRANSITION_WIRE, Transition
from dac_ros.weights import PolicyWeights

TASK = "InvertedPendulum-v5"
SMALL = {"hidden": (8, 8), "batch_size": 4, "warmup_steps": 2}
DAC_SMALL = {**SMALL, "disc_hidden": (8, 8), "rnd_hidden": (8, 8), "rnd_epochs": 2}


class Wire(RecordingWire):
    """Records the run's calls as the learner node would publish them: `events` as (kind, payload)."""

    def __init__(self) -> None:
        super().__init__()
        self.senders = 0
        self.fit_watched = False
        self.code: int | None = None

    def publish_ack(self, ack: Ack, durable_eval: int) -> None:
        self.events.append(("ack", ack))

    def publish_weights(self, weights: PolicyWeights) -> None:
        self.events.append(("weights", weights.version))

    def log_rejection(self, kind: str, reason: str) -> None:
        self.events.append(("rejected", (kind, reason)))

    def batch_senders(self) -> int:
        return self.senders

    def subscribe_demonstrations(self) -> None:
        self.events.append(("subscribed", DEMONSTRATIONS))

    def watch_fit(self, on: bool) -> None:
        self.fit_watched = on

    def train(self, on: bool) -> None:
        self.events.append(("train", on))

    def fatal(self, message: str, exit_code: int = 2) -> None:
        self.code = exit_code
        self.events.append(("fatal", message))

    def finish(self, exit_code: int = 0) -> None:
        self.code = exit_code
        self.events.append(("finish", exit_code))

    def acks(self) -> list[tuple[int, int, bool]]:
        """(seq, next_seq, nack) of the acks since the last take (all kinds are cleared)."""
        return [(a.seq, a.next_seq, a.nack) for a in self.take("ack")]

    def lines(self, kind: str = "") -> list[str]:
        return [p for k, p in self.events if k == kind or (not kind and k in ("info", "warning", "error"))]


def make(
    lockstep: bool = True,
    total: int = 20,
    algorithm: str = "sac",
    eval_episodes: int = 0,
    clock: FakeClock | None = None,
    algo: dict | None = None,
    demo_count: int = 0,
    **run_kw: Any,
) -> tuple[LearnerRun, Wire, FakeClock]:
    clock = clock or FakeClock()
    wire = Wire()
    run = RunConfig(
        task=TASK,
        algorithm=algorithm,
        seed=3,
        total_steps=total,
        eval_interval=0,
        eval_episodes=eval_episodes,
        algo=algo or (DAC_SMALL if algorithm == "dac" else SMALL),
        **run_kw,
    )
    session = learner_session(run, log=lambda line: None)
    learner = LearnerRun(session, wire, clock, lockstep=lockstep, demo_count=demo_count)
    learner.begin()
    learner.start()
    return learner, wire, clock


def tr(seq: int, actor: str = "actor0", task: str = TASK, episode: int = 0, end: bool = False) -> Transition:
    rng = np.random.default_rng(seq)
    obs = (0.1 * rng.standard_normal(4)).astype(np.float32)
    action = rng.uniform(-1.0, 1.0, 1).astype(np.float32)
    return Transition(seq, actor, episode, seq, 0, task, obs, action, 1.0, 1.0, obs + 0.01, False, end)


def feed(run: LearnerRun, seqs, actor: str = "actor0") -> None:
    for s in seqs:
        run.transition(tr(s, actor))


def evaluation(step: int, returns=(10.0, 12.0), version: int = 3) -> EvaluationRecord:
    return EvaluationRecord(TASK, "sac", 3, step, version, list(returns))


class Columns:
    """A TransitionBatch's columns, as dac_ros.ros.convert.BatchColumns gives them."""

    def __init__(self, ts: list[Transition]):
        self.ts, self.n = ts, len(ts)
        self.strings = {name: getattr(ts[0], name) for name, kind in TRANSITION_WIRE if kind == "string"}
        self.cols: dict[str, np.ndarray] = {
            name: np.stack([np.asarray(getattr(t, name)) for t in ts])
            for name, kind in TRANSITION_WIRE
            if kind not in ("string", "std_msgs/Header")
        }
        self.ragged: list[str] = []

    def rows(self) -> list[Transition]:
        return list(self.ts)


# ---- transitions ----------------------------------------------------------------------------------------
def test_transitions_in_order_are_trained_on_and_each_acked_in_lockstep():
    run, wire, _ = make()
    assert wire.take("weights") == [1] and run.state == "warmup"
    feed(run, range(5))
    assert wire.acks() == [(s, s + 1, False) for s in range(5)]
    c = run.counters
    assert (run.core.env_steps, c.received, c.accepted, c.last_seq, c.gaps, c.rejected) == (5, 5, 5, 4, 0, 0)
    assert run.core.update_steps > 0 and run.state == "training"  # past warm-up: K updates per transition
    assert run.status_values()["env_step"] == 5


def test_a_gap_in_lockstep_is_accepted_counted_and_named():
    run, wire, _ = make()
    feed(run, [0, 1, 4])
    assert run.core.env_steps == 3 and run.counters.gaps == 2
    assert any("seq 4 from 'actor0'" in line and "2 seq(s) missing (2..3)" in line for line in wire.lines("warning"))
    assert run.receiver.losses() == "2 transition(s) never arrived (actor0 seq 2..3)"


def test_a_gap_when_free_running_is_nacked_and_filled_by_the_re_sends():
    run, wire, _ = make(lockstep=False)
    feed(run, [0, 3])
    assert wire.acks() == [(0, 1, True)]  # ask for seq 1 again; seq 3 is dropped uncounted
    assert run.core.env_steps == 1 and run.counters.rejected == 0
    feed(run, [1, 2, 3])
    assert run.core.env_steps == 4 and run.counters.gaps == 0 and run.receiver.losses() == ""


def test_free_running_train_slice_ticks_when_the_timer_of_tick_is_late():
    """rclpy's events executor may leave the 0.5 s tick timer unserved while train_slice's keeps the learner busy:
    train_slice then repeats the nack itself once TICK_PERIOD has passed, and not before."""
    run, wire, clock = make(lockstep=False, total=50)
    feed(run, range(4))
    feed(run, [6])  # 4, 5 lost: the nack
    assert wire.acks()[-1] == (3, 4, True)
    wire.events.clear()
    clock.advance(TICK_PERIOD / 2)
    run.train_slice()
    assert not [a for a in wire.acks() if a[2]]  # not due yet
    clock.advance(NACK_PERIOD)
    run.train_slice()  # no run.tick() call: the slice ticks
    assert (3, 4, True) in wire.acks()
    assert run.ticked_at == clock()


def test_a_duplicate_is_rejected_and_acked_again_in_lockstep():
    run, wire, _ = make()
    feed(run, [0, 1])
    wire.take("ack")
    feed(run, [1])
    assert wire.acks() == [(1, 2, False)]  # its ack was lost or late: the sim gets it again
    c = run.counters
    assert (run.core.env_steps, c.duplicates, c.rejected, c.accepted) == (2, 1, 1, 2)
    assert "seq already seen (last accepted 1)" in c.last_error


def test_a_learner_without_checkpoint_asks_for_seq_0_and_repeats_the_nack():
    run, wire, clock = make()
    feed(run, [5])
    assert "'actor0' sends seq 5 first, seq(s) 0..4 did not arrive" in wire.lines("warning")[0]
    assert wire.acks() == [(-1, 0, True)] and run.core.env_steps == 0 and run.counters.accepted == 0
    clock.advance(NACK_PERIOD)
    wire.events.clear()
    run.tick()
    assert wire.acks() == [(0, 0, True)]
    feed(run, [6])  # sent before the sim saw the nack: dropped
    assert run.core.env_steps == 0
    feed(run, range(0, 7))  # the sim re-sends its log from seq 0
    assert run.core.env_steps == 7 and run.counters.gaps == 0


def test_content_problems_are_rejected_by_kind():
    run, wire, _ = make()
    t = tr(0)
    t.obs = np.array([0.0, np.nan, 0.0, 0.0], np.float32)
    run.transition(t)
    run.transition(tr(0, task="Hopper-v5"))
    c = run.counters
    assert (c.rejected_nonfinite, c.rejected_task, run.core.env_steps) == (1, 1, 0)
    feed(run, [0])
    assert run.core.env_steps == 1


def test_a_valid_batch_is_taken_row_by_row_and_a_ragged_one_is_rejected():
    run, wire, _ = make(lockstep=False)
    run.batch(Columns([tr(s) for s in range(4)]))
    assert run.core.env_steps == 4 and run.counters.accepted == 4
    broken = Columns([tr(s) for s in range(4, 7)])
    broken.ragged = ["reward"]
    broken.cols["reward"] = np.zeros(3, np.float32)
    wire.events.clear()
    run.batch(broken)  # its first row is refused; what follows it is dropped: the sim is asked for seq 4 again
    assert run.core.env_steps == 4 and run.counters.rejected_shape == 1 and run.counters.received == 7
    assert "seq 4 from 'actor0' (episode 0, step 4): batch column reward has no value per row (3 rows)" in (
        run.counters.last_error
    )
    assert wire.acks() == [(3, 4, True)]


def test_free_running_singles_are_taken_only_while_no_sim_publishes_batches():
    run, wire, clock = make(lockstep=False)
    wire.senders = 1
    assert not run.takes_singles()
    wire.senders = 0
    assert not run.takes_singles()  # counted at most every half second
    clock.advance(0.6)
    assert run.takes_singles()
    lockstep, _, _ = make()
    assert lockstep.takes_singles()


# ---- the update budget and the step budget ---------------------------------------------------------------
def test_free_running_updates_run_up_to_the_budget_then_the_timer_pauses_until_one_is_due():
    run, wire, _ = make(lockstep=False)
    feed(run, range(5))
    assert run.core.update_steps == 0  # free-running: stored only
    run.train_slice()  # the clock stands still: the slice ends when the budget does
    assert run.core.update_steps == 4  # K = 1 per transition after the 2 of warm-up: 5 - 2 + 1
    assert ("train", False) in wire.events and not run.training and run.state == "training"
    wire.events.clear()
    feed(run, [5])
    assert wire.take("train") == [True] and run.training
    run.replay_ratio = 2.0  # a runtime parameter
    run.train_slice()
    assert run.core.update_steps == 2 * (6 - 2 + 1)


def test_a_free_running_ack_names_the_policy_version_only_once_no_update_is_due():
    """Free-running, the ack's policy version is 0 while updates are due (the final evaluation waits for a
    version), then the learner's current one; lockstep, always the one the actor must use."""
    run, _, _ = make(lockstep=False, total=5)
    feed(run, range(5))
    assert run.core.update_steps == 0 and run.ack_policy_version() == 0
    run.train_slice()
    assert run.core.update_steps == 4 and run.ack_policy_version() == run.core.policy_version > 1
    locked, _, _ = make(lockstep=True, total=5)
    assert locked.ack_policy_version() == locked.core.policy_version == 1


def test_the_step_budget_is_reached_and_later_transitions_are_acked_not_trained_on():
    run, wire, _ = make(total=3, eval_episodes=1)
    feed(run, range(3))
    assert run.core.env_steps == 3 and run.state != "done"  # the final evaluation is still due
    wire.events.clear()
    feed(run, [3, 4])
    assert run.core.env_steps == 3 and run.receiver.stats.past_budget == 2
    assert [line for line in wire.lines("info") if line.startswith("step budget reached")] == [
        "step budget reached (3 transitions); later ones (first: seq 3 from 'actor0') are not trained on"
    ]
    assert [a[0] for a in wire.acks()] == [3, 4]  # lockstep: acked with the count, which tells the sim
    run.evaluation(evaluation(3))
    assert run.state == "done" and run.exit_code == 0 and wire.code == 0
    assert wire.lines("error") == []
    done = [line for line in wire.lines("info") if line.startswith("done: ")]
    assert len(done) == 1 and "consumed per actor: actor0 3 (seq 0..2); 2 past the budget" in done[0]


# ---- the run's end --------------------------------------------------------------------------------------
def test_a_run_that_ends_with_transitions_missing_exits_with_1_and_says_so_in_one_line():
    run, wire, _ = make(total=6)
    feed(run, [0, 1, 4, 5, 6, 7])  # seqs 2 and 3 never come
    assert run.state == "done" and run.core.env_steps == 6
    assert wire.lines("error") == [
        "run incomplete, exiting with code 1: 2 transition(s) never arrived (actor0 seq 2..3)"
    ]
    assert run.exit_code == 1 and wire.code == 1 and wire.take("finish") == [1]


def test_a_stop_short_of_the_budget_after_the_sims_done_exits_with_1():
    run, wire, clock = make(total=10)
    feed(run, range(3))
    run.peer_status("sim", "done", 0, 10)  # the sim is done with the whole budget taken
    run.tick()
    assert run.state != "done"
    clock.advance(LOCKSTEP_DONE_GRACE + 0.1)
    run.tick()
    assert run.state == "done" and wire.code == 1
    assert wire.lines("error") == [
        "run incomplete, exiting with code 1: the sim is done but nothing more came for 10 s; "
        "3 of 10 transitions consumed"
    ]


def test_a_refused_evaluation_row_is_logged_and_makes_the_run_incomplete(tmp_path: Path):
    results = tmp_path / "results.csv"
    append_csv(results, evaluation(4, returns=(99.0,)))  # an earlier run's row for the final step
    run, wire, _ = make(total=4, eval_episodes=1, results=str(results))
    feed(run, range(4))
    assert run.state != "done"
    run.evaluation(evaluation(4))
    errors = wire.lines("error")
    assert "already holds a different row for step 4" in errors[0]
    assert errors[1:] == [
        f"run incomplete, exiting with code 1: 1 evaluation(s) refused (step(s) 4): {results} holds other rows for them"
    ]
    assert run.state == "done" and wire.code == 1 and [r.returns for r in read_csv(results)] == [[99.0]]


def test_an_evaluation_of_another_task_is_rejected_and_a_re_sent_one_recorded_once(tmp_path: Path):
    results = tmp_path / "results.csv"
    run, wire, _ = make(total=8, eval_episodes=1, results=str(results))
    other = evaluation(4)
    other.task = "Hopper-v5"
    run.evaluation(other)
    assert run.counters.rejected_task == 1 and not results.exists()
    run.evaluation(evaluation(4))
    run.evaluation(evaluation(4))
    assert [r.env_step for r in read_csv(results)] == [4]
    assert sum("evaluation at step 4 (policy v3)" in line for line in wire.lines("info")) == 1


# ---- demonstrations -------------------------------------------------------------------------------------
def demos(n: int, task: str = TASK) -> list[Transition]:
    return [tr(i, "expert", task=task, episode=i // 10, end=i % 10 == 9) for i in range(n)]


def test_demonstrations_arriving_on_the_stream_then_the_fit_then_the_queued_transitions():
    run, wire, _ = make(algorithm="dac", demo_count=20)
    assert run.collector is not None and run.state == LEARNER_DEMOS_STATE
    assert f"waiting for demonstrations on {DEMONSTRATIONS}" in wire.lines("info")
    assert ("subscribed", DEMONSTRATIONS) in wire.events
    feed(run, range(3))  # accepted and queued: not trained on, not acked
    assert run.counters.accepted == 3 and len(run.queue) == 3 and wire.take("ack") == []
    for t in demos(20):
        run.demonstration(t)
    assert run.status_values()["demo_size"] == 20
    run.check_demonstrations()
    assert run.fit is not None and wire.fit_watched and not run.ready
    assert any(line.startswith("setting 20 demonstration transitions from /dac/demonstrations (demo_count 20")
               for line in wire.lines("info"))  # fmt: skip
    run.fit.join()
    run.check_fit()
    assert run.ready and not wire.fit_watched and run.core.demo_size == 20
    assert [a.seq for a in wire.take("ack")] == [0, 1, 2] and run.core.env_steps == 3
    run.demonstration(tr(200, "expert"))  # the set is complete: a late one is refused
    assert run.counters.duplicates == 1


def test_the_end_marker_completes_the_set_and_wrong_task_demonstrations_stop_the_run():
    run, wire, clock = make(algorithm="dac")
    for t in demos(12):
        run.demonstration(t)
    run.peer_status("bag_player", DEMOS_DONE_STATE, 12, 0)
    assert "end marker from bag_player: 12 demonstration transitions" in wire.lines("info")
    run.check_demonstrations()
    assert run.fit is not None
    run.fit.join()
    run.check_fit()
    assert run.ready
    wrong, wire2, clock2 = make(algorithm="dac")
    for t in demos(5, task="Hopper-v5"):
        wrong.demonstration(t)
    wrong.check_demonstrations()
    assert wire2.code is None  # not yet: the stream may still bring the right ones
    clock2.advance(6.0)
    wrong.check_demonstrations()
    assert wire2.code == 2 and wrong.state == "error"
    assert wire2.take("fatal") == [f"{DEMONSTRATIONS}: demonstrations of 'Hopper-v5', expected '{TASK}'"]


# ---- checkpoints ----------------------------------------------------------------------------------------
def test_a_resumed_learner_asks_for_the_seq_after_its_checkpoint_and_a_stop_writes_one(tmp_path: Path):
    run, wire, _ = make(checkpoint_dir=str(tmp_path), checkpoint_interval=4)
    feed(run, range(6))
    assert run.session.last_checkpoint_step == 4 and run.receiver.durable == {"actor0": 3}
    assert wire.take("ack")[-1].durable_seq == 3
    run.close()
    assert "stopped: checkpoint at 6 transitions" in wire.lines("info")[-1]
    again, wire2, _ = make(checkpoint_dir=str(tmp_path), checkpoint_interval=4)
    assert again.core.env_steps == 6 and again.receiver.consumed == {"actor0": 5}
    feed(again, [9])
    assert "this learner needs seq 6 next (it resumed from its checkpoint)" in wire2.lines("info")[-1]
    assert wire2.acks() == [(5, 6, True)]  # the restarted sim steps on behind: asked for seq 6
    feed(again, range(6, 10))
    assert again.core.env_steps == 10 and again.counters.gaps == 0


def test_the_names_are_the_topics_and_learnerrun_imports_no_rclpy():
    from dac_ros.ros import topics

    assert (DEMONSTRATIONS, DEMOS_DONE_STATE, LEARNER_DEMOS_STATE) == (
        topics.DEMONSTRATIONS,
        topics.DEMOS_DONE_STATE,
        topics.LEARNER_DEMOS_STATE,
    )
    code = "import sys, dac_ros.run.learnerrun; print(sorted(m for m in sys.modules if m.split('.')[0] == 'rclpy'))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"
