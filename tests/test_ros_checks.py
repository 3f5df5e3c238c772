"""What the nodes check, without DDS: transition validation and sequence tracking, the completion rules
of a streamed demonstration set and parameter validation (the launcher and the ros2 shim: test_launch.py)."""

from __future__ import annotations

import numpy as np
import pytest

from dac_ros.config import RunConfig
from dac_ros.ros.checks import Counters, DemoCollector, TransitionChecker, check_policy_arch
from dac_ros.ros.params import coerce, field_docs
from dac_ros.types import Transition

TASK = "InvertedPendulum-v5"


def transition(
    seq: int,
    actor: str = "actor0",
    obs_dim: int = 4,
    action=(0.1,),
    task: str = TASK,
    episode: int = 0,
    reward: float = 0.0,
) -> Transition:
    obs = np.zeros(obs_dim, np.float32)
    return Transition(
        seq, actor, episode, seq, 0, task, obs, np.array(action, np.float32), reward, 0.0, obs, False, False
    )


def test_checker_accepts_in_order_counts_gaps_and_rejects_duplicates():
    c = TransitionChecker(TASK, 4, 1)
    assert all(c.check(transition(s)).ok for s in (0, 1, 2))
    v = c.check(transition(5))
    assert v.ok and v.gap == 2 and "2 seq(s) missing (3..4)" in v.reason
    for seq in (5, 4, 0):
        v = c.check(transition(seq))
        assert not v.ok and v.kind == "duplicate" and "last accepted 5" in v.reason
    assert c.check(transition(0, actor="actor1")).ok  # sequences are per actor
    k = c.counters
    assert (k.received, k.accepted, k.gaps, k.duplicates, k.rejected, k.last_seq) == (8, 5, 2, 3, 3, 0)
    assert Counters().reject("shape", "x") == "x"  # the reason comes back, for the log line


@pytest.mark.parametrize(
    "bad, kind, words",
    [
        (dict(obs_dim=3), "shape", "obs has 3 values, expected 4"),
        (dict(action=(0.1, 0.2)), "shape", "action has 2 values, expected 1"),
        (dict(action=(float("nan"),)), "nonfinite", "non-finite action[0]=nan"),
        (dict(reward=float("inf")), "nonfinite", "non-finite reward inf"),
        (dict(task="Hopper-v5"), "task", "task 'Hopper-v5', this learner trains"),
    ],
)
def test_checker_rejects_bad_content_naming_what_and_where(bad, kind, words):
    c = TransitionChecker(TASK, 4, 1)
    v = c.check(transition(7, actor="a9", **bad))
    assert not v.ok and v.kind == kind and words in v.reason and "seq 7 from 'a9'" in v.reason
    assert c.counters.rejected == 1 and c.counters.last_error == v.reason
    assert c.check(transition(0, actor="a9")).ok  # a rejected message does not advance the sequence


def test_demo_collector_completion_rules():
    now = 100.0
    by_count = DemoCollector(TransitionChecker(TASK, 4, 1), count=3, idle_timeout=1.0)
    for s in range(2):
        by_count.add(transition(s), now)
    assert not by_count.complete(now + 50)  # demo_count wins over the idle timeout
    by_count.add(transition(2), now)
    assert by_count.complete(now) and "demo_count 3" in by_count.done_reason

    marker = DemoCollector(TransitionChecker(TASK, 4, 1), idle_timeout=1.0)
    marker.add(transition(0), now)
    marker.marker(3, now)
    assert not marker.complete(now + 0.5)
    marker.add(transition(1), now + 0.6)
    assert not marker.complete(now + 1.2)
    assert marker.complete(now + 1.7) and "1 missing" in marker.done_reason
    assert marker.checker.counters.gaps == 1

    idle = DemoCollector(TransitionChecker(TASK, 4, 1), idle_timeout=2.0)
    assert not idle.complete(now + 10)  # nothing yet: keep waiting
    idle.add(transition(0, episode=5), now)
    idle.add(transition(0, actor="other", episode=5), now)
    assert not idle.complete(now + 1) and idle.complete(now + 2)
    demos = idle.demonstrations()
    assert len(demos) == 2 and demos.n_trajectories == 2  # (actor, episode) pairs renumbered apart


def test_policy_arch_check():
    layout = '{"arch": {"kind": "TanhGaussianPolicy", "hidden": [32, 32]}, "tensors": []}'
    assert check_policy_arch(layout, (32, 32)) == ""
    assert "hidden layers [32, 32], this actor's policy has [256, 256]" in check_policy_arch(layout, (256, 256))
    assert "no policy architecture" in check_policy_arch("not json", (32, 32))


@pytest.mark.parametrize(
    "name, value, default, words",
    [
        ("task", "Nope-v0", "Hopper-v5", "unknown task 'Nope-v0'"),
        ("algorithm", "ppo9", "dac", "unknown algorithm 'ppo9'"),
        ("total_steps", 0, 100, "out of range [1, inf]"),
        ("eval_episodes", -1, 10, "out of range [0, 10000]"),
        ("seed", 1.5, 0, "not an integer"),
        ("lr", 0.0, 3e-4, "out of range (0.0, 1.0]"),
        ("gamma", float("nan"), 0.99, "out of range"),
        ("hidden", [32, 0], (256, 256), "non-empty list of positive integers"),
        ("mode", "turbo", "lockstep", "not one of lockstep, free"),
        ("use_kl_reward", 1, True, "not a bool"),
    ],
)
def test_parameter_values_are_checked(name, value, default, words):
    with pytest.raises(ValueError) as e:
        coerce(name, value, default)
    assert words in str(e.value)


def test_parameter_values_are_converted():
    assert coerce("lr", 1, 3e-4) == 1.0 and isinstance(coerce("lr", 1, 3e-4), float)
    assert coerce("hidden", [64, 64], (256, 256)) == (64, 64)
    assert coerce("task", TASK, "Hopper-v5") == TASK
    assert field_docs(RunConfig)["reward_delay"].startswith("N: delayed reward window")
