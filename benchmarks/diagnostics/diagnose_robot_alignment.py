"""How well a demonstration bag's (observation, action) pairs line up, judged by the policy that produced them
(docs/robot.md, "Measured"): for each transition, the distance of the recorded action from the expert's mean
action at the step's own observation, at the one before and at the one after. A bag recorded in the sim
(bags/hopper) pairs each action with its own observation; an import that pairs an observation with the command
given for the one before (a command not yet in at the tick) or after (an observation already old) shows it here.
Also, for a live recording (`--teleop`, the bag of the robot's own topics), the JointState stamps against the
import's tick grid, and the command delays after the JointState they answer.

    source scripts/env.sh && python benchmarks/diagnostics/diagnose_robot_alignment.py runs/x/imported bags/hopper
        [--teleop runs/x/teleop --rate 100]
"""

from __future__ import annotations

import argparse
import importlib.util
import sys
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[2]
TASK = "Hopper-v5"
EXPERT = ROOT / "bags" / "experts" / TASK / "best"


def expert_mean():
    from dac_ros.envs import env_spec

    spec = importlib.util.spec_from_file_location("make_demo_bag", ROOT / "scripts" / "make_demo_bag.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    actor, _ = module.load_expert(TASK, EXPERT, env_spec(TASK), 0)

    @torch.no_grad()
    def mean(obs: np.ndarray) -> np.ndarray:
        a, _ = actor.policy(torch.as_tensor(np.asarray(obs, np.float32)), deterministic=True)
        return a.numpy()

    return mean


def pairs(bag: str, mean) -> dict:
    from dac_ros.bags import read_demonstrations

    d = read_demonstrations(bag, task=TASK)
    obs, act, episode = np.asarray(d.obs), np.asarray(d.actions), np.asarray(d.episode_ids)
    m = mean(obs)
    k = np.arange(1, len(obs) - 1)
    k = k[(episode[k - 1] == episode[k]) & (episode[k + 1] == episode[k])]  # steps inside a trajectory
    dist = np.stack([np.linalg.norm(act[k] - m[k + j], axis=1) for j in (0, -1, 1)])  # own, before, after
    closest = np.argmin(dist, axis=0)
    return {
        "transitions": len(obs),
        "own": float(np.median(dist[0])),
        "before": float(np.median(dist[1])),
        "after": float(np.median(dist[2])),
        "closest_own": float(np.mean(closest == 0)),
        "closest_before": float(np.mean(closest == 1)),
        "closest_after": float(np.mean(closest == 2)),
    }


def teleop(bag: str, rate: float) -> None:
    from dac_ros.bags import read_messages

    js, cmd = [], []
    for m in read_messages(bag, topics=["/joint_states", "/effort_controller/commands"]):
        if m.topic == "/joint_states":
            s = m.message.header.stamp
            js.append(s.sec + s.nanosec * 1e-9)
        else:
            cmd.append(m.log_time_ns * 1e-9)
    js, cmd = np.asarray(js), np.asarray(cmd)
    period = 1.0 / rate
    phase = ((js - js[0]) / period - np.round((js - js[0]) / period)) * period * 1e3
    print(
        f"teleop {bag}: {len(js)} JointStates, {len(cmd)} commands; JointState stamp against the grid of the "
        f"first (ms): median {np.median(phase):+.2f}, 5% {np.percentile(phase, 5):+.2f}, 95% "
        f"{np.percentile(phase, 95):+.2f}; after the tick (> 0): {np.mean(phase > 0):.0%}"
    )
    intervals = np.diff(js) * 1e3
    print(
        f"  JointState intervals (ms): median {np.median(intervals):.2f}, 1% {np.percentile(intervals, 1):.2f}, "
        f"99% {np.percentile(intervals, 99):.2f}; {np.mean(intervals > 1.5 * period * 1e3):.1%} over 1.5 periods"
    )
    k = np.searchsorted(js, cmd) - 1  # the JointState each command follows
    ok = k >= 0
    delay = (cmd[ok] - js[k[ok]]) * 1e3
    print(
        f"  command logged after the latest JointState (ms): median {np.median(delay):.2f}, 90% "
        f"{np.percentile(delay, 90):.2f}, 99% {np.percentile(delay, 99):.2f}"
    )


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("bags", nargs="+")
    p.add_argument("--teleop", default="")
    p.add_argument("--rate", type=float, default=100.0)
    a = p.parse_args()
    mean = expert_mean()
    for bag in a.bags:
        r = pairs(bag, mean)
        print(
            f"{bag}: {r['transitions']} transitions; |action - expert mean| median at its own observation "
            f"{r['own']:.3f}, at the one before {r['before']:.3f}, at the one after {r['after']:.3f}; closest: own "
            f"{r['closest_own']:.0%}, before {r['closest_before']:.0%}, after {r['closest_after']:.0%}"
        )
    if a.teleop:
        teleop(a.teleop, a.rate)
    return 0


if __name__ == "__main__":
    sys.exit(main())
