"""Faults over real DDS (docs/ros.md, "Faults and restarts"): a stop and a restart, a learner killed and
restarted while sim and actor run (lockstep and free-running), a sim killed and restarted, a pair of a fleet
killed and restarted, forged transitions and weights, wrong-task demonstrations, and Status during a
demonstration fit. Small settings; every wait is on an event with a generous bound."""

from __future__ import annotations

import dataclasses
import os
import re
import signal
from pathlib import Path

import numpy as np
import pytest
import rclpy  # noqa: F401  (fail loudly, not skip, when ROS is not importable)
from dac_msgs.msg import PolicyWeights, Status, TrainerAck, Transition, TransitionBatch
from test_ros_system import (
    BASE,
    DAC,
    RUN_TIMEOUT,
    SAC,
    TASK,
    Board,
    demo_transitions,
    expected_version,
    start_system,
    transition_resends,
    wait_for_exit,
)

from dac_ros.ros import topics
from dac_ros.ros.convert import ack_msg, batch_to_transitions, transition_to_msg, weights_to_msg
from dac_ros.run.demos import save_npz
from dac_ros.types import Demonstrations
from dac_ros.types import Transition as TransitionData
from dac_ros.weights import PolicyWeights as PolicyWeightsData
from dac_ros.weights import pack_module

pytestmark = pytest.mark.dds

ROOT = Path(__file__).resolve().parent.parent


def rows(path: Path) -> list[int]:
    """The env steps of a results CSV's rows, in file order."""
    return [int(r.split(",")[3]) for r in path.read_text().splitlines()[1:]]


def consumed_per_actor(log: str) -> tuple[dict[str, tuple[int, int, int]], int]:
    """The learner's `done:` line: actor -> (transitions consumed by this incarnation, first seq, last seq), and
    the count past the budget."""
    m = re.search(r"consumed per actor: (.*); (\d+) past the budget", log)
    assert m is not None, log[-3000:]
    per_actor = {
        a: (int(n), int(lo), int(hi)) for a, n, lo, hi in re.findall(r"(\S+) (\d+) \(seq (\d+)\.\.(\d+)\)", m.group(1))
    }
    return per_actor, int(m.group(2))


def assert_rows_once(path: Path, expected: list[int]) -> None:
    """Every evaluation row of the schedule in the results CSV, each once."""
    steps = rows(path)
    assert sorted(steps) == expected and len(set(steps)) == len(steps), steps


def assert_clean(*procs) -> None:
    for p in procs:
        log = p.log()
        assert "Traceback" not in log and "[FATAL]" not in log and "Exception" not in log, f"{p.name}:\n{log[-3000:]}"


def run_killing_one(nodes, probe, board, params: dict, victim: str, at: int, killed_from: str):
    """start_system; SIGKILL `victim` (learner, actor or sim) once the learner consumed `at`; a new one with the
    same parameters; the run to its end, every node exiting cleanly. (learner, actor, sim) as the run ended, and
    `killed_from`'s env_step at the kill."""
    procs = dict(zip(("learner", "actor", "sim"), start_system(nodes, params)))
    probe.spin_until(lambda: board.get("learner", "env_step") >= at, RUN_TIMEOUT, f"{at} steps", board.describe)
    procs[victim].kill(signal.SIGKILL)
    assert procs[victim].wait(10) == -signal.SIGKILL
    killed_at = board.get(killed_from, "env_step")
    procs[victim] = nodes(f"{victim}_node", params, name=victim)
    wait_for_exit(probe, board, list(procs.values()))
    assert_clean(*procs.values())
    return procs["learner"], procs["actor"], procs["sim"], killed_at


def learner_resumed_at(log: str) -> int:
    return int(log.split("resumed from ")[1].split(": ")[1].split(" ")[0])


def test_stop_writes_checkpoints_and_a_restart_continues_at_the_step(nodes, probe, tmp_path):
    """SIGINT to every node mid-run (as the launcher forwards Ctrl-C): final checkpoints, no tracebacks;
    started again with the same parameters, the run continues where it stopped: every transition trained
    on exactly once (K=1 update each after warm-up) and every evaluation row written once."""
    total, warmup = 900, 200
    params = {
        **BASE,
        **SAC,
        "total_steps": total,
        "warmup_steps": warmup,
        "eval_interval": 300,
        "eval_episodes": 1,
        "checkpoint_dir": str(tmp_path / "ckpt"),
        "checkpoint_interval": 10_000,
        "run_id": "stop",
        "results": str(tmp_path / "results.csv"),
        "ack_timeout": 1.0,
        "transition_readers": 2,
    }  # the learner and this test's probe: it must see every transition
    board = Board(probe)
    first = start_system(nodes, params)
    probe.spin_until(lambda: board.get("learner", "env_step") >= 400, RUN_TIMEOUT, "400 steps", board.describe)
    for p in first:
        p.kill(signal.SIGINT)
    for p in first:
        assert p.wait(60) == 0, p.log()[-3000:]
    assert_clean(*first)
    learner_log = first[0].log()
    assert "stopped: checkpoint at" in learner_log and "stopped: checkpoint at step" in first[2].log()
    stopped_at = int(learner_log.split("stopped: checkpoint at ")[1].split(" ")[0])
    assert 400 <= stopped_at < 600  # before the next evaluation (Status every 0.2 s: a few steps late at most)
    assert rows(tmp_path / "results.csv") == [300]

    second = start_system(nodes, params)
    wait_for_exit(probe, board, second)
    assert_clean(*second)
    assert f"{stopped_at} transitions consumed so far" in second[0].log()
    s = board.status["learner"]
    assert s.env_step == total and s.update_step == total - warmup + 1, board.describe()
    assert s.gaps == 0 and s.rejected == 0, board.describe()
    assert rows(tmp_path / "results.csv") == [300, 600, 900]
    assert sorted(board.transitions) == list(range(total))


def test_learner_killed_and_restarted_loses_nothing(nodes, probe, tmp_path):
    """SIGKILL of the learner after a checkpoint, a new learner with the same parameters, sim and actor left
    running: the sim re-sends what the new learner lacks, which retrains it as the old one did, so every
    transition is trained on once, acted on with the expected policy version, and every row is written."""
    total, warmup = 1200, 200
    params = {
        **BASE,
        **SAC,
        "total_steps": total,
        "warmup_steps": warmup,
        "eval_interval": 400,
        "eval_episodes": 1,
        "checkpoint_dir": str(tmp_path / "ckpt"),
        "checkpoint_interval": 300,
        "run_id": "kill",
        "results": str(tmp_path / "results.csv"),
        "ack_timeout": 1.0,
        "transition_readers": 2,
    }  # the learner and this test's probe: it must see every transition
    board = Board(probe)
    restarted, actor, sim, killed_at = run_killing_one(nodes, probe, board, params, "learner", 750, "sim")
    log = restarted.log()
    resumed_at = learner_resumed_at(log)
    assert resumed_at < killed_at, (resumed_at, killed_at)  # the sim had to re-send
    assert "asking for it" in log or resumed_at == killed_at
    s = board.status["learner"]
    assert s.env_step == total and s.update_step == total - warmup + 1, board.describe()
    assert s.gaps == 0, board.describe()
    assert sorted(board.transitions) == list(range(total))
    for seq, m in board.transitions.items():  # the actor acted on the restarted learner's weights
        assert m.policy_version == expected_version(seq, warmup), f"transition {seq} acted with v{m.policy_version}"
    assert board.status["actor"].policy_version == s.policy_version
    assert sorted(rows(tmp_path / "results.csv")) == [400, 800, 1200]
    assert len(set(rows(tmp_path / "results.csv"))) == 3


def test_learner_killed_before_its_first_checkpoint_is_re_sent_everything_from_seq_0(nodes, probe, tmp_path):
    """Issue 34: lockstep, the default checkpoint interval (none before the end), the learner SIGKILLed after an
    evaluation and started again. It used to take the sim's next seq as a gap, train on what came after it
    and exit 0, with the sim's re-sent evaluations written a second time. Now, with no checkpoint, it asks for
    seq 0: the sim re-sends its whole log, every transition is trained on once, each row stands once (the
    re-sent ones are identical and not written again), and every node exits 0."""
    total, warmup = 900, 300
    params = {
        **BASE,
        **SAC,
        "total_steps": total,
        "warmup_steps": warmup,
        "eval_interval": 300,
        "eval_episodes": 1,
        "checkpoint_dir": str(tmp_path / "ckpt"),
        "checkpoint_interval": 10_000,
        "run_id": "nockpt",
        "results": str(tmp_path / "results.csv"),
        "ack_timeout": 1.0,
    }
    board = Board(probe)
    # killed once its own Status reports 650 consumed (past the evaluation at 600); the sim's Status, published on
    # its own timer, may still say 648 then, so the learner's is the one read back
    restarted, actor, sim, killed_at = run_killing_one(nodes, probe, board, params, "learner", 650, "learner")
    log = restarted.log()
    assert "resumed from" not in log and killed_at >= 650
    assert "seq(s) 0.." in log and "asking for them" in log, log[-3000:]  # the nack for seq 0
    assert "already holds this evaluation at step 300" in log and "already holds this evaluation at step 600" in log
    per_actor, past = consumed_per_actor(log)
    assert per_actor == {"actor0": (total, 0, total - 1)} and past == 0, per_actor
    s = board.status["learner"]
    assert s.env_step == total and s.update_step == total - warmup + 1 and s.gaps == 0, board.describe()
    assert "run incomplete" not in log
    assert_rows_once(tmp_path / "results.csv", [300, 600, 900])


def test_sim_killed_and_restarted_loses_nothing(nodes, probe, tmp_path):
    """Lockstep: SIGKILL of the sim mid-run, a new sim with the same parameters, learner and actor left running.
    The new sim resumes from its checkpoint behind the learner, re-sends its log (duplicates, re-acked) and
    steps on without publishing what the learner has: every transition trained on once, seqs contiguous, every
    evaluation row written once."""
    total, warmup = 1200, 200
    params = {
        **BASE,
        **SAC,
        "total_steps": total,
        "warmup_steps": warmup,
        "eval_interval": 400,
        "eval_episodes": 1,
        "checkpoint_dir": str(tmp_path / "ckpt"),
        "checkpoint_interval": 300,
        "run_id": "simkill",
        "results": str(tmp_path / "results.csv"),
        "ack_timeout": 1.0,
    }
    board = Board(probe)
    learner, actor, restarted, killed_at = run_killing_one(nodes, probe, board, params, "sim", 750, "learner")
    resumed_at = int(restarted.log().split("resumed from ")[1].split(" at step ")[1].split(" ")[0])
    assert 0 < resumed_at <= killed_at, (resumed_at, killed_at)  # behind the learner: it had to catch up
    s = board.status["learner"]
    assert s.env_step == total and s.update_step == total - warmup + 1, board.describe()
    assert s.gaps == 0 and s.rejected == s.duplicates, board.describe()  # only re-sends refused
    per_actor, past = consumed_per_actor(learner.log())
    assert per_actor == {"actor0": (total, 0, total - 1)} and past == 0, per_actor
    assert_rows_once(tmp_path / "results.csv", [400, 800, 1200])


def test_free_running_learner_killed_and_restarted_loses_nothing(nodes, probe, tmp_path):
    """Free-running: SIGKILL of the learner after a checkpoint while sim and actor step on, a new learner with
    the same parameters: it nacks the sim's first live transition and the sim re-sends its log from the seq
    asked for. Every transition consumed once (the old incarnation's up to the checkpoint, the new one's from
    there, contiguous), no gap, every evaluation row written once (the sim re-publishes the ones the new
    learner's checkpoint lacks)."""
    total, warmup = 1800, 300
    params = {
        **BASE,
        **SAC,
        "mode": "free",
        "total_steps": total,
        "warmup_steps": warmup,
        "eval_interval": 600,
        "eval_episodes": 1,
        "checkpoint_dir": str(tmp_path / "ckpt"),
        "checkpoint_interval": 400,
        "run_id": "freekill",
        "results": str(tmp_path / "results.csv"),
        "rate_hz": 150.0,
    }
    board = Board(probe)
    restarted, actor, sim, killed_at = run_killing_one(nodes, probe, board, params, "learner", 900, "learner")
    log = restarted.log()
    resumed_at = learner_resumed_at(log)
    assert 0 < resumed_at <= killed_at, (resumed_at, killed_at)
    s = board.status["learner"]
    assert s.env_step == total and s.gaps == 0, board.describe()
    per_actor, past = consumed_per_actor(log)
    assert per_actor == {"actor0": (total - resumed_at, resumed_at, total - 1)}, per_actor  # from the checkpoint on
    assert "asking for it" in log or "asking for them again" in log or past == 0
    assert_rows_once(tmp_path / "results.csv", [600, 1200, 1800])


def test_a_pair_of_a_fleet_killed_and_restarted_loses_nothing(nodes, probe, tmp_path):
    """Two lockstep pairs started by hand as the launcher starts them (`-p pair:=1 -r __node:=sim1`); pair 1's
    actor and sim SIGKILLed (its machine died) and started again. Pair 0 is held (SIGSTOP) meanwhile, so the
    fleet's budget is not spent before pair 1 is back. Each pair's seqs are consumed once, contiguous from 0,
    total_steps in all; every evaluation row once."""
    total, warmup = 1800, 300
    params = {
        **BASE,
        **SAC,
        "total_steps": total,
        "warmup_steps": warmup,
        "eval_interval": 600,
        "eval_episodes": 1,
        "checkpoint_dir": str(tmp_path / "ckpt"),
        "checkpoint_interval": 300,
        "run_id": "fleetkill",
        "results": str(tmp_path / "results.csv"),
        "ack_timeout": 5.0,
    }
    pair1 = {**params, "pair": 1}
    board = Board(probe)
    learner, actor, sim = start_system(nodes, params)
    actor1 = nodes("actor_node", pair1, name="actor1")
    sim1 = nodes("sim_node", pair1, name="sim1")
    probe.spin_until(lambda: board.get("sim1", "env_step") >= 500, RUN_TIMEOUT, "500 steps of pair 1", board.describe)
    os.kill(sim.pid, signal.SIGSTOP)
    try:
        for p in (sim1, actor1):
            p.kill(signal.SIGKILL)
            assert p.wait(10) == -signal.SIGKILL
        held_at = board.get("learner", "env_step")
        actor1 = nodes("actor_node", pair1, name="actor1")
        sim1 = nodes("sim_node", pair1, name="sim1")
        # pair 1 is back once the learner consumes again (only pair 1 can feed it now)
        probe.spin_until(
            lambda: board.get("learner", "env_step") >= held_at + 50,
            RUN_TIMEOUT,
            "the restarted pair's transitions",
            board.describe,
        )
    finally:
        os.kill(sim.pid, signal.SIGCONT)
    procs = [learner, actor, sim, actor1, sim1]
    wait_for_exit(probe, board, procs)
    assert_clean(*procs)
    assert "resumed from" in sim1.log()
    s = board.status["learner"]
    assert s.env_step == total and s.gaps == 0 and s.rejected == s.duplicates, board.describe()
    per_actor, _ = consumed_per_actor(learner.log())
    assert set(per_actor) == {"actor0", "actor1"}, per_actor
    assert sum(n for n, _, _ in per_actor.values()) == total
    for a, (n, lo, hi) in per_actor.items():  # seqs 0..n-1 of each pair, each consumed once
        assert n > 0 and lo == 0 and hi == n - 1, (a, per_actor[a])
    assert_rows_once(tmp_path / "results.csv", [600, 1200, 1800])


def test_a_done_sim_asked_to_resend_exits_when_the_learner_is_done(nodes, probe, tmp_path):
    """Free-running: the learner (here the probe) nacks the sim's first seq once the sim is done, then says it is
    done itself. The sim ends its re-send and exits 0 (it used to keep replaying for a learner that had left and
    never exit: a fleet whose learner ended hung on its sims)."""
    total, run_id, incarnation = 200, "nackdone", 7
    params = {
        **BASE,
        **SAC,
        "mode": "free",
        "total_steps": total,
        "warmup_steps": total,
        "eval_interval": 0,
        "eval_episodes": 0,  # no final evaluation: the probe is no learner that names its last policy
        "run_id": run_id,
    }
    board = Board(probe)
    # the sim's reader, as a learner reads a free-running sim: its batches, each transition to the board
    probe.node.create_subscription(
        TransitionBatch,
        topics.TRANSITION_BATCHES,
        lambda m: [board.on_transition(transition_to_msg(t)) for t in batch_to_transitions(m)],
        topics.TRANSITION_BATCHES_QOS,
    )
    acks = probe.node.create_publisher(TrainerAck, topics.TRAINER_ACK, topics.ACK_QOS)
    status = probe.node.create_publisher(Status, topics.STATUS, topics.STATUS_QOS)

    def learner_status(state: str, steps: int) -> None:
        status.publish(Status(node="learner", run_id=run_id, incarnation=incarnation, state=state, env_step=steps))

    learner_status("training", 0)
    actor, sim = nodes("actor_node", params), nodes("sim_node", params)
    # the sim's done Status and its last Transitions come on different topics, in no fixed order: wait for both
    probe.spin_until(
        lambda: board.get("sim", "state") == "done" and len(board.transitions) >= total,
        RUN_TIMEOUT,
        "the sim's done and its transitions",
        board.describe,
    )
    assert sorted(board.transitions) == list(range(total))
    acks.publish(ack_msg("actor0", 0, 0, 0, 0, run_id, incarnation, next_seq=0, nack=True))
    probe.spin_until(lambda: "re-sending" in sim.log(), 60, "the sim's re-send", lambda: sim.log()[-3000:])
    learner_status("done", total)
    wait_for_exit(probe, board, [sim, actor])
    assert "the learner asks for seq 0 on" in sim.log()
    assert_clean(sim, actor)


def test_a_done_free_running_sim_re_sends_a_tail_the_learner_lacks(nodes, probe, tmp_path):
    """Free-running: the learner (here the probe) lost the sim's last 3 transitions; nothing later comes that
    would show it a gap. It sends its position every 0.5 s from the start, as a learner does (next seq: the one
    after the latest it has, never past 197; no nack). Once the sim is done and that position stands still for
    TAIL_STALL (2 s from the sim's done), the sim re-sends 197..199 (the same transitions) and nothing below.
    The learner's `done` then ends it (exit 0)."""
    total, run_id, incarnation, have = 200, "tail", 7, 197
    params = {
        **BASE,
        **SAC,
        "mode": "free",
        "total_steps": total,
        "warmup_steps": total,
        "eval_interval": 0,
        "eval_episodes": 0,  # no final evaluation: the probe is no learner that names its last policy
        "run_id": run_id,
        "rate_hz": 100.0,
    }  # 2 s of steps: positions come meanwhile
    board = Board(probe)
    acks = probe.node.create_publisher(TrainerAck, topics.TRAINER_ACK, topics.ACK_QOS)
    status = probe.node.create_publisher(Status, topics.STATUS, topics.STATUS_QOS)
    arrivals: list[int] = []  # free-running: the transitions of the sim's batches, in order
    first_obs: dict[int, bytes] = {}
    resent_differs: list[int] = []

    def on_batch(m: TransitionBatch) -> None:
        for t in batch_to_transitions(m):
            if first_obs.setdefault(t.seq, t.obs.tobytes()) != t.obs.tobytes():
                resent_differs.append(t.seq)
            arrivals.append(t.seq)

    probe.node.create_subscription(TransitionBatch, topics.TRANSITION_BATCHES, on_batch, topics.TRANSITION_BATCHES_QOS)

    def learner_status(state: str, steps: int) -> None:
        status.publish(Status(node="learner", run_id=run_id, incarnation=incarnation, state=state, env_step=steps))

    def position() -> None:  # durable_seq -1: the sim keeps its log
        next_seq = min(max(arrivals, default=-1) + 1, have)
        acks.publish(ack_msg("actor0", max(next_seq - 1, 0), next_seq, 0, 0, run_id, incarnation, next_seq=next_seq))

    learner_status("training", 0)
    timer = probe.node.create_timer(0.5, position)
    actor, sim = nodes("actor_node", params), nodes("sim_node", params)
    probe.spin_until(
        lambda: board.get("sim", "state") == "done" and len(set(arrivals)) >= total,
        RUN_TIMEOUT,
        "the sim's done and its transitions",
        board.describe,
    )
    sent = len(arrivals)
    assert sorted(set(arrivals)) == list(range(total)), arrivals
    probe.spin_until(
        lambda: len(arrivals) >= sent + total - have,
        30,
        "the tail re-sent",
        lambda: f"{arrivals[sent:]}\n{sim.log()[-3000:]}",
    )
    probe.spin(1.0)
    tail = arrivals[sent:]
    assert tail[: total - have] == list(range(have, total)) and min(tail) >= have, tail  # nothing the learner has
    assert resent_differs == []  # the same transitions, not new steps
    assert f"position stays at seq {have}" in sim.log(), sim.log()[-3000:]
    timer.cancel()
    learner_status("done", total)
    wait_for_exit(probe, board, [sim, actor])
    assert_clean(sim, actor)


def test_a_free_running_learner_asks_a_new_sim_for_the_first_transitions_it_missed(nodes, probe, tmp_path):
    """Free-running: a sim's first transitions can be lost before the learner's reader has matched the sim's
    writer (DDS matching is not symmetric; seen at a run's start as 'seq 2 ...: 2 seq(s) missing (0..1)', which
    left a whole run 2 short). The learner (here fed by the probe in the sim's place) first hears actor0 at seq 2:
    it nacks for seq 0 and drops seqs 2..5 uncounted; the stream again from 0 is consumed once, no gap."""
    total, run_id = 40, "firstlost"
    params = {
        **BASE,
        **SAC,
        "mode": "free",
        "total_steps": total,
        "warmup_steps": total,
        "eval_interval": 0,
        "eval_episodes": 0,
        "run_id": run_id,
    }  # no final evaluation: the budget ends the run
    board = Board(probe)
    nacks: list[int] = []
    probe.node.create_subscription(
        TrainerAck, topics.TRAINER_ACK, lambda m: nacks.append(m.next_seq) if m.nack else None, topics.ACK_QOS
    )
    pub = probe.node.create_publisher(Transition, topics.TRANSITIONS, topics.TRANSITIONS_QOS)
    stream = [dataclasses.replace(t, seq=i, actor_id="actor0") for i, t in enumerate(demo_transitions(10)[:total])]
    learner = nodes("learner_node", params, name="learner")
    probe.spin_until(
        lambda: pub.get_subscription_count() >= 1 and board.get("learner", "state", "") == "warmup",
        RUN_TIMEOUT,
        "the learner's reader",
        board.describe,
    )
    probe.spin(1.0)  # the learner's reader matches the probe's writer too
    for t in stream[2:6]:
        pub.publish(transition_to_msg(t))
    probe.spin_until(lambda: 0 in nacks, 30, "the learner's nack for seq 0", lambda: learner.log()[-3000:])
    assert board.get("learner", "env_step") == 0  # seqs 2..5 dropped, not consumed
    for t in stream:
        pub.publish(transition_to_msg(t))
    wait_for_exit(probe, board, [learner])
    s = board.status["learner"]
    assert (s.env_step, s.gaps, s.duplicates) == (total, 0, 0), board.describe()
    per_actor, past = consumed_per_actor(learner.log())
    assert per_actor == {"actor0": (total, 0, total - 1)} and past == 0, per_actor
    assert "asking for them" in learner.log()
    assert_clean(learner)


def test_a_done_lockstep_sim_re_sends_its_log_to_a_restarted_learner(nodes, probe, tmp_path):
    """Lockstep: the learner (the probe) acks every transition without making it durable, so the sim that is
    done keeps its log. A restarted learner (a newer incarnation's Status) gets the oldest logged transition
    unasked and then, one per ack, the rest in order, the same transitions; its `done` ends the sim (exit 0)."""
    total, run_id = 120, "donere"
    params = {
        **BASE,
        **SAC,
        "total_steps": total,
        "warmup_steps": total,
        "eval_interval": 0,
        "eval_episodes": 1,
        "run_id": run_id,
    }
    board = Board(probe)
    acks = probe.node.create_publisher(TrainerAck, topics.TRAINER_ACK, topics.ACK_QOS)
    status = probe.node.create_publisher(Status, topics.STATUS, topics.STATUS_QOS)
    learner = {"incarnation": 1}
    received: list[tuple[int, int]] = []  # (incarnation acking it, seq), in arrival order

    def on_transition(m: Transition) -> None:
        inc = learner["incarnation"]
        received.append((inc, m.seq))
        acks.publish(ack_msg(m.actor_id, m.seq, m.seq + 1, 0, 1, run_id, inc))  # durable_seq -1: keep it all

    probe.node.create_subscription(Transition, topics.TRANSITIONS, on_transition, topics.TRANSITIONS_QOS)

    def learner_status(state: str) -> None:
        status.publish(Status(node="learner", run_id=run_id, incarnation=learner["incarnation"], state=state))

    learner_status("training")
    from dac_ros.algos.common.networks import TanhGaussianPolicy

    weights = probe.node.create_publisher(PolicyWeights, topics.POLICY, topics.POLICY_QOS)  # the initial policy
    layout, data = pack_module(
        TanhGaussianPolicy(4, 1, (32, 32), -3 * np.ones(1), 3 * np.ones(1)),
        {"kind": "TanhGaussianPolicy", "obs_dim": 4, "act_dim": 1, "hidden": [32, 32]},
    )
    weights.publish(weights_to_msg(PolicyWeightsData(1, "sac", TASK, 4, 1, layout, data, 0, run_id, 1)))
    actor, sim = nodes("actor_node", params), nodes("sim_node", params)
    probe.spin_until(lambda: board.get("sim", "state") == "done", RUN_TIMEOUT, "the sim's done", board.describe)
    assert [s for i, s in received if i == 1] == list(range(total))
    probe.spin(1.0)
    assert sim.alive(), sim.log()[-3000:]  # it keeps the log the learner has not made durable
    learner["incarnation"] = 2
    learner_status("training")
    probe.spin_until(
        lambda: [s for i, s in received if i == 2] == list(range(total)),
        120,
        "the whole log re-sent to the new learner",
        lambda: f"{received[-20:]}\n{sim.log()[-3000:]}",
    )
    learner_status("done")
    wait_for_exit(probe, board, [sim, actor])
    assert_clean(sim, actor)
    assert board.resent_differs == []  # the same transitions, not new steps


def test_forged_transition_seq_far_ahead_is_rejected_and_poisons_nothing(nodes, probe, tmp_path):
    total, warmup = 800, 300
    params = {**BASE, **SAC, "total_steps": total, "warmup_steps": warmup, "eval_interval": 0, "eval_episodes": 1}
    board = Board(probe)
    procs = start_system(nodes, params)
    pub = probe.node.create_publisher(Transition, topics.TRANSITIONS, topics.TRANSITIONS_QOS)
    probe.spin_until(
        lambda: board.get("learner", "env_step") >= 100 and pub.get_subscription_count() >= 1,
        RUN_TIMEOUT,
        "100 steps",
        board.describe,
    )
    forged = TransitionData(
        10**9,
        "actor0",
        0,
        0,
        0,
        TASK,
        np.zeros(4, np.float32),
        np.zeros(1, np.float32),
        0.0,
        0.0,
        np.zeros(4, np.float32),
        False,
        False,
    )
    pub.publish(transition_to_msg(forged))
    probe.spin_until(
        lambda: board.get("learner", "rejected_peer") >= 1, 60, "the forged seq's rejection", board.describe
    )
    wait_for_exit(probe, board, procs)
    s = board.status["learner"]
    assert s.env_step == total and s.update_step == total - warmup + 1 and s.gaps == 0, board.describe()
    assert s.duplicates <= transition_resends(procs[2].log()), board.describe()  # only the sim's own re-sends
    assert (s.rejected_peer, s.rejected) == (1, 1 + s.duplicates)
    assert "ahead of the last accepted" in procs[0].log()


def test_forged_policy_weights_are_rejected_and_poison_nothing(nodes, probe, tmp_path):
    """A version far ahead from the run's own learner incarnation, and weights of another run: both refused;
    the actor keeps following the learner (every transition acted on with the expected version)."""
    total, warmup = 800, 300
    params = {
        **BASE,
        **SAC,
        "total_steps": total,
        "warmup_steps": warmup,
        "eval_interval": 0,
        "eval_episodes": 1,
        "run_id": "forge",
    }
    board = Board(probe)
    procs = start_system(nodes, params)
    pub = probe.node.create_publisher(PolicyWeights, topics.POLICY, topics.POLICY_QOS)
    probe.spin_until(
        lambda: board.get("learner", "env_step") >= warmup + 50 and pub.get_subscription_count() >= 2,
        RUN_TIMEOUT,
        "training",
        board.describe,
    )
    from dac_ros.algos.common.networks import TanhGaussianPolicy

    policy = TanhGaussianPolicy(4, 1, (32, 32), -3 * np.ones(1), 3 * np.ones(1))
    layout, data = pack_module(policy, {"kind": "TanhGaussianPolicy", "obs_dim": 4, "act_dim": 1, "hidden": [32, 32]})
    incarnation = board.status["learner"].incarnation
    assert incarnation > 0
    for k, run_id in enumerate(("forge", "another-run"), 1):  # one at a time: the topic keeps the last only
        pub.publish(weights_to_msg(PolicyWeightsData(10**9, "sac", TASK, 4, 1, layout, data, 0, run_id, incarnation)))
        probe.spin_until(
            lambda k=k: board.get("actor", "rejected_peer") >= k, 60, f"forged weights {k}'s rejection", board.describe
        )
    wait_for_exit(probe, board, procs)
    s, a = board.status["learner"], board.status["actor"]
    assert s.env_step == total and a.policy_version == s.policy_version
    assert a.rejected_peer == 2
    for seq, m in board.transitions.items():
        assert m.policy_version == expected_version(seq, warmup), f"transition {seq} acted with v{m.policy_version}"
    log = procs[1].log()
    assert "versions ahead of the held" in log and "of run 'another-run'" in log


def test_wrong_task_demonstrations_are_refused_from_a_file(nodes, tmp_path):
    learner = nodes("learner_node", {**BASE, **DAC, "task": "HalfCheetah-v5", "demos": str(ROOT / "bags/walker2d")})
    assert learner.wait(120) == 2, learner.log()[-3000:]
    assert "[FATAL]" in learner.log() and "demonstrations of 'Walker2d-v5', expected 'HalfCheetah-v5'" in learner.log()


def test_wrong_task_demonstrations_are_refused_from_the_stream(nodes, probe, tmp_path):
    learner = nodes("learner_node", {**BASE, **DAC, "task": "HalfCheetah-v5", "demo_idle_timeout": 2.0})
    demo_pub = probe.node.create_publisher(Transition, topics.DEMONSTRATIONS, topics.DEMONSTRATIONS_QOS)
    marker_pub = probe.node.create_publisher(Status, topics.STATUS, topics.STATUS_QOS)
    rng = np.random.default_rng(0)
    for seq in range(20):  # Walker2d-v5 has HalfCheetah-v5's dims (17/6): only the name tells them apart
        demo_pub.publish(
            transition_to_msg(
                TransitionData(
                    seq,
                    "expert",
                    0,
                    seq,
                    0,
                    "Walker2d-v5",
                    rng.standard_normal(17).astype(np.float32),
                    rng.uniform(-1, 1, 6).astype(np.float32),
                    1.0,
                    1.0,
                    rng.standard_normal(17).astype(np.float32),
                    False,
                    False,
                )
            )
        )
    marker_pub.publish(Status(node=topics.DEMOS_DONE_NODE, state=topics.DEMOS_DONE_STATE, demo_size=20))
    probe.spin_until(
        lambda: not learner.alive(), 120, "the learner to refuse the stream", lambda: learner.log()[-3000:]
    )
    assert learner.proc.returncode == 2, learner.log()[-3000:]
    log = learner.log()
    assert "[FATAL]" in log and "demonstrations of 'Walker2d-v5', expected 'HalfCheetah-v5'" in log


def test_status_flows_while_the_learner_fits_its_demonstrations(nodes, probe, tmp_path):
    """The RND fit (Eq. 14) runs off the executor thread: the learner's Status keeps coming meanwhile, and
    the sim (lockstep) neither re-sends nor sees its transition rejected."""
    base = demo_transitions(episodes=40)
    demos = Demonstrations.from_transitions(
        [
            TransitionData(
                i,
                "expert",
                i // len(base),
                i % len(base),
                0,
                TASK,
                t.obs,
                t.action,
                t.reward,
                t.true_reward,
                t.next_obs,
                t.terminated,
                t.truncated,
            )
            for i, t in enumerate(base * 20)
        ]
    )
    path = tmp_path / "demos.npz"
    save_npz(path, demos)
    params = {
        **BASE,
        **DAC,
        "rnd_hidden": [256, 256],
        "rnd_epochs": 40,
        "total_steps": 300,
        "warmup_steps": 200,
        "eval_interval": 0,
        "eval_episodes": 1,
        "demos": str(path),
        "ack_timeout": 0.5,
        "status_period": 0.1,
    }
    seen: list[str] = []
    probe.node.create_subscription(
        Status, topics.STATUS, lambda m: seen.append(m.state) if m.node == "learner" else None, topics.STATUS_SUB_QOS
    )
    board = Board(probe)
    procs = start_system(nodes, params)
    wait_for_exit(probe, board, procs)
    fitting = seen.index(topics.LEARNER_DEMOS_STATE)
    after = next(i for i, s in enumerate(seen) if s in ("warmup", "training"))
    assert after - fitting >= 3, seen[:40]  # periodic Status while the set-up ran
    log, sim_log = procs[0].log(), procs[2].log()
    fit_end = [ros_log_time(line) for line in log.splitlines() if "demonstrations set from" in line]
    assert fit_end, log[-2000:]
    # The hold: nothing is re-sent while the learner fits. After it, an ack later than 0.5 s on a loaded
    # machine is re-sent as designed, and the learner refuses the copy as a duplicate (nothing else).
    resent = [ros_log_time(line) for line in sim_log.splitlines() if "re-sending it" in line]
    assert all(t > fit_end[0] for t in resent), (fit_end, resent)
    learner = board.status["learner"]
    assert learner.env_step == 300 and learner.gaps == 0 and learner.rejected == learner.duplicates, board.describe()


def ros_log_time(line: str) -> float:
    """The time stamp of a ROS log line `[LEVEL] [seconds.nanos] [node]: ...`."""
    return float(line.split("] [", 2)[1])
