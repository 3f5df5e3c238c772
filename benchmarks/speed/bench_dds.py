#!/usr/bin/env python
"""Cost of the distributed system, in one invocation:

1. env steps/s of the full DDS pipeline (sim, actor and learner nodes as processes, launched by dac-launch;
   the learner receives, validates, stores and acks every transition but does no update: K=0) against
   in-process stepping of the same environment with the same policy (SimLoop + PolicyActor, no DDS), as a
   ratio; lockstep (4 DDS hops per step: Observation, Action, Transition, TrainerAck) and free-running
   (2 hops on the critical path). Both sides act with the initial 256x256 policy (no warm-up), 1 torch thread.
2. latency of a PolicyWeights broadcast for a 256x256 policy: publish (conversion included) in one process,
   receive and convert to numpy in this one (median and p99 over --broadcasts, sent at 20 Hz), and with
   PolicyActor.load_weights (what the actor node does) on top.

    .venv/bin/python benchmarks/speed/bench_dds.py [--task Hopper-v5] [--steps 3000] [--broadcasts 200]

Targets: ratio >= 0.5, broadcast p99 < 20 ms. Last line: one JSON object with the figures.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # benchmarks/: harness.py
from harness import print_machine  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
BIN = Path(sys.executable).parent


def in_process_steps_per_s(task: str, steps: int, seed: int) -> float:
    """SimLoop + PolicyActor with the initial policy of a TrainingCore: what the three nodes do, minus DDS."""
    from dac_ros.config import config_for
    from dac_ros.run.actor import PolicyActor
    from dac_ros.run.core import TrainingCore
    from dac_ros.run.simloop import SimLoop

    loop = SimLoop(task, seed, 10, steps, warmup_steps=0, eval_interval=0, eval_episodes=0, algorithm="sac")
    core = TrainingCore(loop.spec, "sac", seed=seed, algo_config=config_for("sac", task, {"device": "cpu"}))
    actor = PolicyActor(loop.spec, seed=seed)
    actor.load_weights(core.weights())
    t0 = time.perf_counter()
    while (req := loop.request()) is not None:
        action = actor.act(req.obs, deterministic=req.evaluation, warmup=req.warmup)
        loop.feed(action, actor.version)
    return steps / (time.perf_counter() - t0)


def dds_steps_per_s(task: str, steps: int, seed: int, mode: str, domain: int, out: Path) -> float:
    """Launch the three nodes; the sim's own figure (first Observation to last step) of the run."""
    params = {
        "task": task,
        "algorithm": "sac",
        "seed": seed,
        "total_steps": steps,
        "warmup_steps": 0,
        "updates_per_step": 0,
        "eval_episodes": 0,
        "mode": mode,
        "threads": 1,
        "device": "cpu",
        "checkpoint_dir": "",
        "results": "",
        "rerun": "none",
    }
    args = [f"{k}:={v}" for k, v in params.items()] + [f"domain_id:={domain}", f"output:={out / mode}"]
    run = subprocess.run([str(BIN / "dac-launch"), *args], capture_output=True, text=True, timeout=600)
    m = re.search(r"\[sim\]: done: (\d+) steps in ([\d.]+) s", run.stdout)
    if run.returncode != 0 or m is None:
        raise RuntimeError(f"dac-launch {mode} failed ({run.returncode}):\n{run.stdout[-3000:]}{run.stderr[-2000:]}")
    return int(m.group(1)) / float(m.group(2))


PUBLISHER = r"""
import sys, time
import rclpy
from dac_msgs.msg import PolicyWeights as Msg
from dac_ros.config import config_for
from dac_ros.run.core import TrainingCore
from dac_ros.envs import env_spec
from dac_ros.ros.convert import weights_to_msg
from dac_ros.ros.topics import POLICY, POLICY_QOS
task, n, period = sys.argv[1], int(sys.argv[2]), float(sys.argv[3])
weights = TrainingCore(env_spec(task), "sac", algo_config=config_for("sac", task, {"device": "cpu"})).weights()
rclpy.init()
node = rclpy.create_node("bench_weights_publisher")
pub = node.create_publisher(Msg, POLICY, POLICY_QOS)
while pub.get_subscription_count() == 0:
    time.sleep(0.05)
time.sleep(1.0)
for i in range(n):
    weights.version = i + 1
    weights.update_step = time.monotonic_ns()  # the send time (CLOCK_MONOTONIC is shared by all processes)
    pub.publish(weights_to_msg(weights))
    time.sleep(period)
time.sleep(1.0)
node.destroy_node()
rclpy.try_shutdown()
"""


def broadcast_latency(task: str, n: int, domain: int) -> dict:
    """Publish->receive latency of PolicyWeights between two processes (ms), and with load_weights."""
    import rclpy
    from dac_msgs.msg import PolicyWeights

    from dac_ros.envs import env_spec
    from dac_ros.ros.convert import msg_to_weights
    from dac_ros.ros.topics import POLICY, POLICY_QOS
    from dac_ros.run.actor import PolicyActor

    actor = PolicyActor(env_spec(task))
    receive_ms, load_ms, sizes = [], [], []

    def on_weights(msg) -> None:
        w = msg_to_weights(msg)
        receive_ms.append((time.monotonic_ns() - msg.update_step) / 1e6)
        actor.load_weights(w)
        load_ms.append((time.monotonic_ns() - msg.update_step) / 1e6)
        sizes.append(w.data.size)

    ctx = rclpy.context.Context()
    rclpy.init(context=ctx, domain_id=domain)
    node = rclpy.create_node("bench_weights_subscriber", context=ctx)
    node.create_subscription(PolicyWeights, POLICY, on_weights, POLICY_QOS)
    from rclpy.executors import SingleThreadedExecutor

    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(node)
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), PYTHONPATH=str(ROOT))
    proc = subprocess.Popen([sys.executable, "-c", PUBLISHER, task, str(n), "0.05"], env=env)
    try:
        deadline = time.monotonic() + 60 + n * 0.1
        while proc.poll() is None and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
    finally:
        proc.kill()
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
    if not receive_ms:
        raise RuntimeError("no PolicyWeights received")
    r, lw = np.array(receive_ms), np.array(load_ms)
    return {
        "received": len(r),
        "floats": int(sizes[0]),
        "median_ms": float(np.median(r)),
        "p99_ms": float(np.percentile(r, 99)),
        "with_load_median_ms": float(np.median(lw)),
        "with_load_p99_ms": float(np.percentile(lw, 99)),
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--task", default="Hopper-v5")
    p.add_argument("--steps", type=int, default=3000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--broadcasts", type=int, default=200)
    p.add_argument("--domain-id", type=int, default=0, help="ROS_DOMAIN_ID to use (0: one derived from the pid)")
    a = p.parse_args(argv)
    from dac_ros.ros.node_main import ros_environment

    ros_environment()
    domain = a.domain_id or (os.getpid() % 100 + 1)
    torch.set_num_threads(1)
    info = print_machine()
    print(f"task {a.task}, {a.steps} steps, 256x256 policy, 1 torch thread, ROS_DOMAIN_ID {domain}", flush=True)
    with tempfile.TemporaryDirectory() as tmp:  # the baseline before and after the DDS runs (load drifts)
        before = in_process_steps_per_s(a.task, a.steps, a.seed)
        lockstep = dds_steps_per_s(a.task, a.steps, a.seed, "lockstep", domain, Path(tmp))
        free = dds_steps_per_s(a.task, a.steps, a.seed, "free", domain, Path(tmp))
        after = in_process_steps_per_s(a.task, a.steps, a.seed)
    inproc = (before + after) / 2
    print(f"in-process (SimLoop + PolicyActor): {inproc:8.0f} steps/s (before {before:.0f}, after {after:.0f})")
    print(f"DDS lockstep:                       {lockstep:8.0f} steps/s  ratio {lockstep / inproc:.2f}")
    print(f"DDS free-running:                   {free:8.0f} steps/s  ratio {free / inproc:.2f}", flush=True)
    lat = broadcast_latency(a.task, a.broadcasts, domain)
    print(
        f"PolicyWeights broadcast ({lat['floats']} floats, {lat['received']}/{a.broadcasts} received): "
        f"median {lat['median_ms']:.2f} ms, p99 {lat['p99_ms']:.2f} ms; with load_weights median "
        f"{lat['with_load_median_ms']:.2f} ms, p99 {lat['with_load_p99_ms']:.2f} ms",
        flush=True,
    )
    result = {
        "task": a.task,
        "steps": a.steps,
        "inprocess_steps_per_s": round(inproc, 1),
        "load_average": round(os.getloadavg()[0], 2),
        "dds_lockstep_steps_per_s": round(lockstep, 1),
        "lockstep_ratio": round(lockstep / inproc, 3),
        "dds_free_steps_per_s": round(free, 1),
        "free_ratio": round(free / inproc, 3),
        "weights_floats": lat["floats"],
        "broadcasts_received": lat["received"],
        "broadcast_median_ms": round(lat["median_ms"], 3),
        "broadcast_p99_ms": round(lat["p99_ms"], 3),
        "broadcast_with_load_p99_ms": round(lat["with_load_p99_ms"], 3),
        "targets_met": {
            "lockstep_ratio>=0.5": lockstep / inproc >= 0.5,
            "free_ratio>=0.5": free / inproc >= 0.5,
            "p99<20ms": lat["p99_ms"] < 20,
        },
        "machine": info,
    }
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
