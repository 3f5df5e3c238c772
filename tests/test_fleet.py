"""A fleet over real DDS (docs/ros.md, "A fleet"): N sim/actor pairs feed one learner, started by the
launcher's `actors:=N`. Each pair has its own observation/action topics, actor id and seed; only pair 0's
sim evaluates, on the run's one schedule; the run ends when the learner consumed total_steps from all pairs,
and every node ends cleanly. Small settings; every wait is on an event with a generous bound."""

from __future__ import annotations

import csv
import re

import numpy as np
import pytest
import rclpy  # noqa: F401  (fail loudly, not skip, when ROS is not importable)
from test_ros_system import BASE, SAC, TASK, Board, launch

from dac_ros.ros import topics
from dac_ros.run.simloop import SimLoop

FLEET_TIMEOUT = 400


def test_pair_names_ids_and_seeds():
    """Pair 0 keeps today's topics, id and seed; pair i gets its own."""
    assert topics.pair_topic(topics.OBSERVATION, 0) == "/dac/observation"
    assert topics.pair_topic(topics.ACTION, 0) == "/dac/action"
    assert topics.pair_topic(topics.OBSERVATION, 3) == "/dac/pair3/observation"
    assert topics.pair_topic(topics.ACTION, 3) == "/dac/pair3/action"
    assert topics.pair_topic(topics.TRANSITIONS, 3) == topics.TRANSITIONS  # shared, carries the actor id
    assert [topics.pair_actor_id(i) for i in range(3)] == ["actor0", "actor1", "actor2"]
    assert topics.pair_actor_id(2, "robot_b") == "robot_b"
    assert topics.pair_seed(5, 0) == 5 and topics.pair_seed(5, 2) == 5 + 2 * topics.PAIR_SEED_STRIDE
    assert topics.PAIR_SEED_STRIDE % 2 == 1


def feed_until_request(loop: SimLoop, evaluation: bool):
    """Answer the loop's requests with zeros until the next one is (not) an evaluation request."""
    while True:
        req = loop.request()
        if req is None or req.evaluation == evaluation:
            return req
        loop.feed(np.zeros(loop.act_dim, np.float32))


def test_simloop_schedule_on_another_count_runs_each_step_once_in_order():
    """The evaluating sim of a fleet gets the learner's count, ahead of its own: the rounds of the schedule
    it reaches are run in order, labelled with their step, each once (its own schedule skips them later)."""
    loop = SimLoop(TASK, 3, 10, total_steps=40, warmup_steps=5, eval_interval=10, eval_episodes=1)
    for _ in range(3):
        loop.feed(np.zeros(loop.act_dim, np.float32)) if loop.request() else None
    assert loop.schedule_until(25) == [10, 20] and loop.evaluating and loop.eval_step == 10
    assert loop.schedule_until(25) == []  # already scheduled
    state = loop.checkpoint_state()  # a round that has just begun is left out of a checkpoint
    assert state["evaluated"] == -1
    labels = []
    while loop.evaluating:
        req = feed_until_request(loop, evaluation=True)
        assert req is not None and req.evaluation
        out = loop.feed(np.zeros(loop.act_dim, np.float32))
        if out.evaluation is not None:
            labels.append(out.evaluation.env_step)
    assert labels == [10, 20] and loop.evaluated_step == 20 and loop.env_step == 3
    while not loop.done:  # its own steps 10 and 20 are evaluated already; 30 and 40 (the final) are not
        req = loop.request()
        out = loop.feed(np.zeros(loop.act_dim, np.float32))
        if out.evaluation is not None:
            labels.append(out.evaluation.env_step)
    assert labels == [10, 20, 30, 40]
    restored = SimLoop(TASK, 3, 10, total_steps=40, warmup_steps=5, eval_interval=10, eval_episodes=1)
    restored.load_state_dict(loop.state_dict())
    assert restored.schedule_until(40) == [] and restored.done


def launcher_report(out: str) -> dict[str, str]:
    """The launcher's closing report: node -> its line."""
    return {m.group(1): m.group(2) for m in re.finditer(r"^\[launch\] (\w+): (exit code .*)$", out, re.M)}


@pytest.mark.dds
@pytest.mark.parametrize("mode", ["lockstep", "free"])
def test_two_pairs_feed_one_learner_through_the_launcher(mode, domain_id, probe, tmp_path):
    """`actors:=2`: both pairs' transitions are consumed, total_steps in all, each once and none lost; one
    evaluation row per scheduled step (pair 0's seed only); the learner says done and every node exits 0."""
    total, warmup, interval = 3000, 500, 1000
    board = Board(probe)
    params = {
        **BASE,
        **SAC,
        "mode": mode,
        "total_steps": total,
        "warmup_steps": warmup,
        "eval_interval": interval,
        "eval_episodes": 1,
        "ack_timeout": 30.0,
    }
    if mode == "free":  # headroom for a busy learner: what overflows the transition reader's 1000 is a gap (seen
        # at 250 Hz per sim: one gap, on 2 cores with three training runs beside the suite)
        params["rate_hz"] = 100.0
    run = tmp_path / "fleet"
    args = [f"{k}:={v}".replace(" ", "") for k, v in params.items()]
    out = launch(
        args + [f"domain_id:={domain_id}", f"output:={run}", "run_id:=fleet", "actors:=2"],
        tmp_path / "launch.log",
        FLEET_TIMEOUT,
        probe,
    )
    assert "all nodes finished" in out and "[launch] exit code 0" in out, out[-4000:]
    report = launcher_report(out)
    assert set(report) == {"learner", "actor", "sim", "actor1", "sim1"}, out[-4000:]
    for node, line in report.items():
        assert line.startswith("exit code 0 (finished)") and "fatal" not in line, f"{node}: {line}"
    assert "Traceback" not in out and "[FATAL]" not in out

    s = board.status["learner"]
    assert s.state == "done" and s.env_step == total, board.describe()
    # Nothing lost; a transition re-sent after a late ack is refused as a duplicate (the per-actor check below
    # shows each was consumed once), nothing else is rejected.
    assert s.gaps == 0 and s.rejected == s.duplicates, board.describe()
    consumed = re.search(r"consumed per actor: (.*); (\d+) past the budget", out)
    assert consumed is not None, out[-4000:]
    per_actor = {
        a: (int(n), int(lo), int(hi))
        for a, n, lo, hi in re.findall(r"(actor\d+) (\d+) \(seq (\d+)\.\.(\d+)\)", consumed.group(1))
    }
    assert set(per_actor) == {"actor0", "actor1"}, consumed.group(0)
    assert sum(n for n, _, _ in per_actor.values()) == total
    for a, (n, lo, hi) in per_actor.items():  # seqs 0..n-1 of each pair, each consumed once
        assert n > 0 and lo == 0 and hi == n - 1, (a, per_actor[a])

    with open(run / "results.csv", newline="") as f:
        records = list(csv.DictReader(f))
    assert [int(r["env_step"]) for r in records] == [1000, 2000, 3000], records
    assert {int(r["seed"]) for r in records} == {BASE["seed"]}
    assert "pair 1: /dac/pair1/observation, /dac/pair1/action" in out
    assert "ends with the learner" in out or "the learner is done" in out
