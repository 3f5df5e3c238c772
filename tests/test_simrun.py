"""The sim node's decisions (dac_ros.run.simloop.SimRun) without DDS: a real SimLoop, a wire that records what
the node would publish, an injected clock. Each test drives the run as the sim node does: the actor's answers
go to match/act, the learner's acks and Status to ack/learner_status, the 10 ms timer to tick."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from fakes import FakeClock, RecordingWire

from dac_ros.link import BATCH_SIZE, BATCH_WINDOW
from dac_ros.run.evaluation import EpisodeRecord, EvaluationRecord
from dac_ros.run.simloop import (
    DUPLICATE,
    FINISHING_STATE,
    LEARNER_DEMOS_STATE,
    ActRequest,
    SimLoop,
    SimRun,
    StepResult,
)
from dac_ros.types import Transition

TASK = "InvertedPendulum-v5"


class Wire(RecordingWire):
    """Records the run's calls as the sim node would publish them: `events` as (kind, payload)."""

    def __init__(self) -> None:
        super().__init__()
        self.ready = True
        self.exits = 0

    def peers_ready(self) -> bool:
        return self.ready

    def publish_observation(self, req: ActRequest, min_policy_version: int) -> None:
        self.events.append(("observation", (req, min_policy_version)))

    def publish_transition(self, t: Transition) -> None:
        self.events.append(("transition", t))

    def publish_batch(self, ts: list[Transition]) -> None:
        self.events.append(("batch", list(ts)))

    def publish_episode(self, e: EpisodeRecord) -> None:
        self.events.append(("episode", e))

    def publish_evaluation(self, e: EvaluationRecord) -> None:
        self.events.append(("evaluation", e))

    def log_step(self, loop: SimLoop, req: ActRequest | None, out: StepResult) -> None:
        pass

    def timed_out(self, line: str) -> None:
        self.events.append(("timeout", line))

    def exit(self) -> None:
        self.exits += 1

    def seqs(self) -> list[int]:
        """The seqs of every transition published since the last take, singles and batches in order."""
        out: list[int] = []
        for k, p in self.events:
            if k == "transition":
                out.append(p.seq)
            elif k == "batch":
                out += [t.seq for t in p]
        self.events.clear()
        return out

    def lines(self) -> str:
        return "\n".join(p for k, p in self.events if k in ("info", "warning", "timeout"))


def make(
    lockstep: bool,
    total: int = 40,
    eval_interval: int = 0,
    eval_episodes: int = 0,
    clock: FakeClock | None = None,
    **kw: Any,
) -> tuple[SimRun, Wire, FakeClock]:
    clock = clock or FakeClock(50.0)
    wire = Wire()
    loop = SimLoop(TASK, 3, 10, total_steps=total, warmup_steps=5, eval_interval=eval_interval,
                   eval_episodes=eval_episodes)  # fmt: skip
    return SimRun(loop, wire, clock, lockstep=lockstep, **kw), wire, clock


def answer(run: SimRun, version: int = 1) -> bool:
    """The actor: answers the pending request with zeros (False: none pending)."""
    req = run.request
    if req is None:
        return False
    assert run.match(req.seq, req.episode_id) == ""
    run.act(np.zeros(run.loop.act_dim, np.float32), version)
    return True


def ack(run: SimRun, next_seq: int, incarnation: int = 1, durable: int = -1, nack: bool = False, **kw: Any) -> None:
    """The learner's TrainerAck for this sim's actor (its count: `next_seq`, unless given)."""
    env_step = kw.pop("env_step", next_seq)
    run.ack(incarnation, next_seq, durable, kw.pop("durable_eval", -1), nack, env_step, kw.pop("version", 1), 0)


def test_lockstep_starts_when_the_peers_are_matched_and_waits_for_each_ack():
    run, wire, _ = make(lockstep=True)
    wire.ready = False
    run.tick(1.0, 1.0)
    assert run.state == "waiting" and wire.events == []
    wire.ready = True
    run.tick(1.0, 1.0)
    assert "peers matched; stepping" in wire.lines()
    (req, version), *_ = wire.take("observation")
    assert (req.seq, req.warmup, version) == (0, True, 1)  # lockstep asks for the learner's first weights
    assert answer(run)
    assert wire.seqs() == [0] and run.request is None and run.sender.waiting  # one alone, then the ack wait
    ack(run, 1)
    assert run.request is not None and run.request.seq == 1 and not run.sender.waiting
    for seq in range(1, 6):
        assert answer(run)
        assert wire.seqs() == [seq]
        ack(run, seq + 1)
    assert run.step_state() == "training" and run.loop.env_step == 6


def test_an_action_is_matched_to_the_pending_request():
    run, wire, _ = make(lockstep=True)
    run.tick(1.0, 1.0)
    answer(run)
    ack(run, 1)
    req = run.request
    assert req is not None
    assert run.match(req.seq - 1, req.episode_id) == DUPLICATE  # an answer to a re-sent observation
    assert run.match(req.seq + 1, req.episode_id) == f"no such request (pending seq {req.seq})"
    assert run.match(req.seq, req.episode_id + 1).startswith(f"episode {req.episode_id + 1}, the request is")
    run.request = None
    assert run.match(req.seq, req.episode_id) == DUPLICATE


def test_free_running_sends_batches_flushed_at_size_window_and_episode_end_with_singles_mirrored():
    run, wire, clock = make(lockstep=False, total=200)
    run.tick(1.0, 1.0)
    wire.take("observation")
    batches = []
    for _ in range(BATCH_SIZE):
        answer(run, version=0)
        batches += wire.take("batch")  # an episode that ends inside is flushed with its last step
    assert sum(len(b) for b in batches) + len(run.batcher) == BATCH_SIZE
    assert [t.seq for b in batches for t in b] == list(range(BATCH_SIZE - len(run.batcher)))
    answer(run, version=0)
    clock.advance(BATCH_WINDOW)
    run.tick(1.0, 1.0)
    assert [t.seq for t in wire.take("batch")[-1]][-1] == BATCH_SIZE  # the window flushed what waited
    run.mirror = True  # a recorder reads single transitions
    answer(run, version=0)
    assert [k for k, _ in wire.events if k in ("transition", "batch")][0] == "transition"
    assert not run.sender.waiting  # free-running: no ack wait


def test_free_running_first_position_re_sends_nothing_in_flight():
    """A free-running learner's first position (a new incarnation to the sim) arrives while transitions are on
    the wire: the sim steps on without re-sending them (the spurious duplicate of every free-running run)."""
    run, wire, clock = make(lockstep=False, total=200)
    run.tick(1.0, 1.0)
    for _ in range(50):
        answer(run, version=0)
    clock.advance(BATCH_WINDOW)
    run.tick(1.0, 1.0)
    assert wire.seqs() == list(range(50))
    ack(run, 30, incarnation=7)  # the learner holds 0..29; 30..49 are in flight
    assert not run.sender.replaying and "re-sending" not in wire.lines() and wire.seqs() == []
    assert run.request is not None  # stepping on
    ack(run, 30, incarnation=7, nack=True)  # a nack is answered from the log
    assert run.sender.replaying and "the learner asks for seq 30 on" in wire.lines()
    run.tick(1.0, 1.0)
    assert wire.seqs()[:20] == list(range(30, 50))


def test_a_fleet_pair_finishes_at_the_learner_budget_and_ends_with_the_learner():
    run, wire, _ = make(lockstep=False, total=100, evaluator=False)
    run.tick(1.0, 1.0)
    for _ in range(10):
        answer(run, version=0)
    ack(run, 5, env_step=100)  # the other pairs brought the learner to its budget
    assert run.state == "training" and run.request is not None  # the pending request is answered first
    answer(run, version=0)
    assert (
        run.request is None
        and run.state == FINISHING_STATE
        and "the learner's step budget is reached (100 transitions)" in wire.lines()
    )
    assert wire.seqs()[-1] == 10  # what waited in the batch went out
    run.learner_status("learner", "training", 1, 100, 1.0)
    assert run.state == FINISHING_STATE and wire.exits == 0
    run.learner_status("learner", "done", 1, 100, 1.0)
    assert run.state == "done" and wire.exits == 1  # the learner is done: nothing more to hold
    assert "the learner is done (100 transitions); sim stopping" in wire.lines()


def test_a_done_sim_keeps_its_log_until_the_learner_holds_it_durably():
    run, wire, _ = make(lockstep=False, total=20)
    run.tick(1.0, 1.0)
    while answer(run, version=0):
        pass
    assert run.state == "done" and wire.exits == 0 and "keeping 20 transition(s)" in wire.lines()
    ack(run, 20, durable=9)
    assert len(run.sender.log) == 10 and wire.exits == 0
    ack(run, 20, durable=19)
    assert not run.sender.log and wire.exits == 1


def test_the_evaluating_sim_schedules_the_rounds_the_learners_count_reaches(tmp_path):
    run, wire, _ = make(lockstep=False, total=40, eval_interval=10, eval_episodes=1, checkpoint_dir=str(tmp_path))
    run.tick(1.0, 1.0)
    for _ in range(3):
        answer(run, version=0)
    ack(run, 3, env_step=25)  # a fleet's learner is ahead of this sim
    assert run.loop.evaluating and run.loop.eval_step == 10 and run.loop.eval_queue == [20]
    assert run.eval_snapshot is not None and run.eval_snapshot[1] == 10
    while run.loop.evaluating or run.loop.eval_queue:
        req = run.request
        if req is None:  # the round began while the training request was pending: it is answered first
            break
        answer(run)
    evaluations = [p for k, p in wire.events if k == "evaluation"]
    assert [e.env_step for e in evaluations] == [10, 20] and sorted(run.sender.eval_log) == [10, 20]


def test_free_running_the_final_round_waits_for_the_learners_last_policy_and_asks_the_actor_for_it():
    """Free-running, the final round begins only once an ack with every transition consumed names a version
    (> 0: no update is due any more); its requests carry that version, which the actor holds them for. Earlier
    acks (updates still due: version 0; or not every transition consumed) leave the robot of the sim idle."""
    run, wire, _ = make(lockstep=False, total=20, eval_interval=0, eval_episodes=1)
    run.tick(1.0, 1.0)
    while answer(run, version=0):
        pass
    assert run.loop.env_step == 20 and run.request is None and run.state != "done"
    assert "the final evaluation waits for the learner's last updates" in wire.lines()
    ack(run, 15, version=9)  # not every transition consumed: the sim sends no new one, so it re-sends 15..19
    assert run.sender.replaying
    run.tick(1.0, 1.0)
    assert wire.seqs()[-5:] == list(range(15, 20)) and run.request is None
    ack(run, 20, version=0)  # all consumed, updates still due
    assert run.request is None and run.final_version == 0
    ack(run, 20, version=9)
    req = run.request
    assert req is not None and req.evaluation and run.final_version == 9
    asked = [p for k, p in wire.events if k == "observation"][-1]
    assert asked[0] is req and asked[1] == 9
    while answer(run, version=9):
        pass
    evaluations = [p for k, p in wire.events if k == "evaluation"]
    assert [(e.env_step, e.policy_version) for e in evaluations] == [(20, 9)] and run.state == "done"


def test_a_sim_waiting_for_the_final_policy_re_sends_its_log_to_a_restarted_learner():
    """Waiting for the learner's last policy, the sim sends no new transition that would show a restarted learner
    (a new incarnation, resumed from an older checkpoint) what it lacks: its first position re-sends the log
    from the seq it needs, as for a done sim; once it has them all and names its version, the round runs."""
    run, wire, clock = make(lockstep=False, total=20, eval_interval=0, eval_episodes=1)
    run.tick(1.0, 1.0)
    while answer(run, version=0):
        pass
    clock.advance(BATCH_WINDOW)
    run.tick(1.0, 1.0)
    assert wire.seqs() == list(range(20)) and run.awaiting_final_policy()
    ack(run, 20, incarnation=1, version=0)  # the first learner had them all, then was killed
    ack(run, 8, incarnation=2, version=0, env_step=8)  # its successor resumed from the checkpoint at 8
    assert run.sender.replaying and "the learner asks for seq 8 on" in wire.lines()
    run.tick(1.0, 1.0)
    assert wire.seqs() == list(range(8, 20)) and run.request is None
    ack(run, 20, incarnation=2, version=6)
    assert run.request is not None and run.request.evaluation and run.final_version == 6


def test_timeouts_re_send_the_observation_and_the_unacked_transition():
    run, wire, clock = make(lockstep=True)
    run.tick(1.0, 2.0)
    wire.take("observation")
    clock.advance(1.5)
    run.tick(1.0, 2.0)
    assert len(wire.take("observation")) == 1 and run.obs_resends == 1
    answer(run)
    wire.take("transition")
    clock.advance(2.5)
    run.tick(1.0, 2.0)
    assert wire.seqs() == [0] and run.transition_resends == 1
    run.learner_status("learner", LEARNER_DEMOS_STATE, 1, 0, 1.0)  # a learner collecting demonstrations
    clock.advance(2.5)
    run.tick(1.0, 2.0)
    assert wire.seqs() == []  # held while the learner is busy
    run.learner_status("learner", "training", 1, 0, 1.0)
    clock.advance(2.5)
    run.tick(1.0, 2.0)
    assert wire.seqs() == [0]


def test_checkpoint_resume_keeps_the_loop_and_the_log_the_learner_lacks(tmp_path: Path):
    run, wire, _ = make(lockstep=True, total=40, eval_interval=10, eval_episodes=1, checkpoint_dir=str(tmp_path))
    run.tick(1.0, 1.0)
    sent: list[Transition] = []
    while run.loop.env_step < 15:
        if run.request is not None and not run.request.evaluation:
            answer(run)
            sent += wire.take("transition")
            ack(run, run.loop.transition_seq, durable=4, durable_eval=-1)
        else:
            answer(run)
    assert run.sender.eval_log and min(run.sender.log) == 5
    line = run.stop()
    path = tmp_path / "sim_actor0.json"
    assert line == f"stopped: checkpoint at step 15 in {path}"
    saved = json.loads(path.read_text())
    assert [d["seq"] for d in saved["log"]] == list(range(5, 15)) and saved["evaluating"] is False
    again, wire2, _ = make(lockstep=True, total=40, eval_interval=10, eval_episodes=1, checkpoint_dir=str(tmp_path))
    assert f"resumed from {path} at step 15 (10 transition(s) and 1 evaluation(s)" in wire2.lines()
    assert again.loop.env_step == 15 and again.sender.head == 15 and again.min_policy_version == 1
    for t in sent[5:]:
        r = again.sender.log[t.seq]
        assert (r.seq, r.reward, r.episode_id) == (t.seq, t.reward, t.episode_id)
        assert np.array_equal(r.obs, t.obs) and np.array_equal(r.action, t.action)
    wire2.events.clear()
    again.tick(1.0, 1.0)  # lockstep: the oldest the learner may lack goes first, and its evaluation
    assert again.sender.pending is not None and again.sender.pending.seq == 5
    assert [p.seq for k, p in wire2.events if k == "transition"] == [5]
    assert [e.env_step for e in wire2.take("evaluation")] == [10]


def test_a_stop_during_an_evaluation_round_resumes_by_running_the_round_again(tmp_path: Path):
    run, wire, _ = make(lockstep=False, total=40, eval_interval=10, eval_episodes=1, checkpoint_dir=str(tmp_path))
    run.tick(1.0, 1.0)
    while not (run.request is not None and run.request.evaluation):
        answer(run, version=0)
    answer(run)  # one step into the round
    assert run.loop.evaluating and run.loop.eval_step == 10
    run.stop()
    saved = json.loads((tmp_path / "sim_actor0.json").read_text())
    assert saved["evaluating"] == 10 and saved["loop"]["counters"][0] == 10
    again, _, _ = make(lockstep=False, total=40, eval_interval=10, eval_episodes=1, checkpoint_dir=str(tmp_path))
    assert again.loop.evaluating and again.loop.eval_step == 10 and again.loop.env_step == 10


def test_a_broken_checkpoint_is_refused_naming_the_file(tmp_path: Path):
    (tmp_path / "sim_actor0.json").write_text("{not json")
    with pytest.raises(ValueError, match="sim_actor0.json: cannot resume the sim from it"):
        make(lockstep=True, checkpoint_dir=str(tmp_path))


def test_the_state_names_are_the_topics_and_simloop_imports_no_rclpy():
    from dac_ros.ros import topics

    assert (FINISHING_STATE, LEARNER_DEMOS_STATE) == (topics.FINISHING_STATE, topics.LEARNER_DEMOS_STATE)
    code = "import sys, dac_ros.run.simloop; print(sorted(m for m in sys.modules if m.split('.')[0] == 'rclpy'))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


def test_a_checkpoint_folder_for_an_environment_without_a_mujoco_state_is_refused_at_construction(tmp_path):
    loop = SimLoop("Pendulum-v1", 3, 10, total_steps=40, warmup_steps=5, eval_interval=20, eval_episodes=1)
    assert not loop.checkpointable
    with pytest.raises(ValueError, match=r"checkpoint_dir:=.*: task Pendulum-v1 is not a MuJoCo environment"):
        SimRun(loop, Wire(), FakeClock(), lockstep=True, checkpoint_dir=str(tmp_path))
    run = SimRun(loop, Wire(), FakeClock(), lockstep=True)  # without one: no snapshot at a round's start
    run.snapshot_round()
    assert run.eval_snapshot is None
