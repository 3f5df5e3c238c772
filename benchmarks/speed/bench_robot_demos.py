"""Demonstrations recorded live from the stand-in robot against the shipped bag (docs/robot.md, "Measured"): DAC on
Hopper-v5 trained on each, at a small budget, per seed.

1. Record: the stand-in robot (`standin_robot`, Hopper-v5, its JointState on a wall-clock timer) is driven over DDS by
   the shipped expert (bags/experts/Hopper-v5/best, actions sampled as for bags/hopper): a node here assembles each
   JointState into the observation the robot YAML declares (the bridge's own Assembler) and answers it with a
   Float64MultiArray command; a fall (/standin/terminated) is reset through /standin/reset. `dac-bag record` records
   the robot's standard topics meanwhile.
2. `dac-bag import` turns the recording into a demonstration bag (the YAML's rate, the delayed reward of the run).
   The expert hops on past the time limit, so the import cuts the run into 1000-step trajectories (truncated): the
   later ones start mid-stride, not from a reset state as bags/hopper's do.
3. `dac-train --algorithm dac` on the first K trajectories of each bag (the imported and bags/hopper), the same seeds
   and budget, one process per bag with the seeds as one vectorised model (`dac-train --seeds`).
   Prints each evaluation and, per bag, the mean +- sample standard deviation (ddof 1) over the seeds.

    source scripts/env.sh && python benchmarks/speed/bench_robot_demos.py [--trajectories 5] [--steps 10000]
        [--seeds 0,1,2] [--rate 100] [--out runs/bench_robot_demos]
The last line is one JSON object.
"""

from __future__ import annotations

import argparse
import csv
import importlib.util
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import yaml

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # benchmarks/: harness.py
from harness import print_machine  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
BIN = Path(sys.executable).parent
TASK = "Hopper-v5"
CONFIG = ROOT / "dac_ros" / "robot" / "configs" / "standin_hopper.yaml"
EXPERT = ROOT / "bags" / "experts" / TASK / "best"
SHIPPED = ROOT / "bags" / "hopper"
TOPICS = ["/joint_states", "/effort_controller/commands", "/standin/reward", "/standin/terminated"]


def load_expert(seed: int):
    """scripts/make_demo_bag.py's expert loader (the policy that recorded bags/hopper)."""
    from dac_ros.envs import env_spec

    spec = importlib.util.spec_from_file_location("make_demo_bag", ROOT / "scripts" / "make_demo_bag.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    actor, _ = module.load_expert(TASK, EXPERT, env_spec(TASK), seed)
    return actor


def record(out: Path, cfg_path: Path, rate: float, steps: int, seed: int) -> dict:
    """Drive the stand-in with the expert for `steps` of its ticks while `dac-bag record` records; a summary."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Bool, Float64MultiArray
    from std_srvs.srv import Trigger

    from dac_ros.robot import load_config
    from dac_ros.robot.assembly import Assembler

    cfg = load_config(cfg_path)
    actor = load_expert(seed)
    robot = subprocess.Popen(
        [
            str(BIN / "standin_robot"),
            "--ros-args",
            "-p",
            f"task:={TASK}",
            "-p",
            f"rate_hz:={rate}",
            "-p",
            f"seed:={seed}",
        ],
        stdout=open(out / "standin.log", "w"),
        stderr=subprocess.STDOUT,
        start_new_session=True,
    )
    rclpy.init()
    node = rclpy.create_node("expert_teleop")
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    commands = node.create_publisher(Float64MultiArray, cfg.action.topic, 10)
    reset = node.create_client(Trigger, cfg.episode.reset_service)
    assembler = Assembler(cfg.observation)
    state = {"ticks": 0, "falls": 0, "driving": False, "resetting": False, "late": 0}

    def ask_reset() -> None:
        state["resetting"] = True
        future = reset.call_async(Trigger.Request())
        future.add_done_callback(lambda _f: state.update(resetting=False))

    def on_state(msg) -> None:
        stamp = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
        assembler.joint_state(
            cfg.observation.sources[0].topic, list(msg.name), msg.position, msg.velocity, [], stamp, stamp
        )
        a = assembler.assemble()
        if a.obs is None or not state["driving"] or state["resetting"]:
            return
        command = actor.act(a.obs)
        commands.publish(Float64MultiArray(data=[float(v) for v in command]))
        state["ticks"] += 1

    def on_terminated(msg) -> None:
        if msg.data and state["driving"] and not state["resetting"]:
            state["falls"] += 1
            ask_reset()

    node.create_subscription(JointState, TOPICS[0], on_state, 10)
    node.create_subscription(Bool, cfg.episode.end_topic, on_terminated, 10)
    rec = None
    try:
        deadline = time.monotonic() + 120
        while not reset.service_is_ready() and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        if not reset.service_is_ready():
            raise RuntimeError(f"no stand-in robot ({(out / 'standin.log').read_text()[-2000:]})")
        rec = subprocess.Popen(
            [str(BIN / "dac-bag"), "record", "-o", str(out / "teleop"), *TOPICS],
            stdout=open(out / "record.log", "w"),
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
        log = out / "record.log"
        while log.read_text().count("recording /") < len(TOPICS) and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        state["driving"] = True
        ask_reset()  # from a reset state, as bags/hopper's trajectories begin
        while state["ticks"] < steps:
            executor.spin_once(timeout_sec=0.05)
    finally:
        if rec is not None:
            rec.send_signal(signal.SIGINT)
            rec.wait(60)
        robot.send_signal(signal.SIGINT)
        robot.wait(30)
        node.destroy_node()
        rclpy.try_shutdown()
    return {"ticks": state["ticks"], "falls": state["falls"]}


def train(demos: Path, trajectories: int, steps: int, eval_interval: int, seeds: list[int], out: Path, a) -> list:
    """`dac-train --algorithm dac` on the first `trajectories` of `demos`, the seeds as one vectorised model
    (`--seeds`: one process, each seed its own networks, replay and results file). Started, not waited for: the
    Popen and a function that reads its rows once it has exited."""
    cmd = [
        str(BIN / "dac-train"),
        "--task",
        TASK,
        "--algorithm",
        "dac",
        "--demos",
        str(demos),
        "--demo-trajectories",
        str(trajectories),
        "--steps",
        str(steps),
        "--eval-interval",
        str(eval_interval),
        "--eval-episodes",
        str(a.eval_episodes),
        "--seeds",
        ",".join(map(str, seeds)),
        "--threads",
        str(a.threads),
        "--output",
        str(out),
        "--results",
        str(out / "results_s{seed}.csv"),
        "--checkpoint-dir",
        "",
        *(["--set", *a.set] if a.set else []),
    ]
    log = open(out.parent / f"{out.name}.log", "w")
    proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT)
    started = time.monotonic()

    def rows() -> list[dict]:
        if proc.wait() != 0:
            raise RuntimeError(
                f"{' '.join(cmd)}: exit {proc.returncode}\n{(out.parent / f'{out.name}.log').read_text()[-3000:]}"
            )
        seconds = round(time.monotonic() - started, 1)
        result = []
        for seed in seeds:
            csv_rows = list(csv.DictReader((out / f"results_s{seed}.csv").open()))
            result.append(
                {
                    "seed": seed,
                    "return": float(csv_rows[-1]["mean_return"]),
                    "curve": {int(row["env_step"]): float(row["mean_return"]) for row in csv_rows},
                    "seconds": seconds,
                }
            )
        return result

    return rows


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--trajectories", type=int, default=5, help="K: demonstration trajectories of each bag")
    p.add_argument("--steps", type=int, default=10_000, help="DAC's budget (environment steps)")
    p.add_argument("--eval-interval", type=int, default=0, help="evaluations every this many steps (0: at the end)")
    p.add_argument("--seeds", default="0,1,2")
    p.add_argument("--rate", type=float, default=100.0, help="the stand-in's and the import's rate (Hz)")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument(
        "--set", nargs="*", default=[], help="DAC config overrides (dac-train --set), e.g. warmup_steps=1000"
    )
    p.add_argument(
        "--bag",
        action="append",
        default=[],
        metavar="NAME=PATH",
        help="a further demonstration bag to train on beside the two (e.g. another import of the same recording)",
    )
    p.add_argument("--eval-episodes", type=int, default=5)
    p.add_argument("--out", default=f"runs/bench_robot_demos_{time.strftime('%Y%m%d-%H%M%S')}")
    p.add_argument("--imported", default="", help="an imported bag from an earlier run (skips the recording)")
    a = p.parse_args()
    info = print_machine()
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    seeds = [int(s) for s in a.seeds.split(",")]
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    os.environ.setdefault("ROS_DOMAIN_ID", "88")

    cfg = yaml.safe_load(CONFIG.read_text())
    cfg["rate_hz"] = a.rate
    cfg_path = out / "robot.yaml"
    cfg_path.write_text(yaml.safe_dump(cfg))
    result: dict = {
        "task": TASK,
        "trajectories": a.trajectories,
        "steps": a.steps,
        "set": a.set,
        "seeds": seeds,
        "rate_hz": a.rate,
        "machine": info,
        "load_before": list(os.getloadavg()),
    }
    if a.imported:
        imported = Path(a.imported)
    else:
        t = time.monotonic()
        result["recording"] = record(out, cfg_path, a.rate, 1000 * a.trajectories + 200, seeds[0])
        result["recording"]["seconds"] = round(time.monotonic() - t, 1)
        imported = out / "imported"
        proc = subprocess.run(
            [str(BIN / "dac-bag"), "import", str(out / "teleop"), "--robot", str(cfg_path), "-o", str(imported)],
            capture_output=True,
            text=True,
        )
        print(proc.stdout + proc.stderr, end="")
        if proc.returncode != 0:
            return proc.returncode
        result["import"] = proc.stdout.splitlines()
    from dac_ros.bags import read_demonstrations

    bags = [("imported", imported), ("shipped", SHIPPED), *(tuple(b.split("=", 1)) for b in a.bag)]
    for name, bag in bags:
        d = read_demonstrations(bag, task=TASK).first_trajectories(a.trajectories)
        r = list(d.returns.values())
        result[f"{name}_demos"] = {"bag": str(bag), "trajectories": d.n_trajectories, "return_mean": float(np.mean(r))}
        print(f"{name} demonstrations {bag}: {d.n_trajectories} trajectories, true return {np.mean(r):.1f} mean")

    runs: dict[str, list[dict]] = {}
    waits = {}
    for name, bag in bags:  # side by side: the machine's load falls on all alike
        run_out = out / name
        run_out.mkdir(exist_ok=True)
        waits[name] = train(bag, a.trajectories, a.steps, a.eval_interval or a.steps, seeds, run_out, a)
    for name, rows in waits.items():
        runs[name] = rows()
        for row in runs[name]:
            print(
                f"DAC on {name} demonstrations, seed {row['seed']}: {row['return']:.1f} at {a.steps} "
                f"({row['seconds']} s)"
            )
    for name, rows in runs.items():
        r = np.array([row["return"] for row in rows])
        std = float(np.std(r, ddof=1)) if len(r) > 1 else float("nan")
        result[name] = {"returns": r.tolist(), "mean": float(np.mean(r)), "std": std, "runs": rows}
        for step in sorted(rows[0]["curve"]):
            c = np.array([row["curve"][step] for row in rows if step in row["curve"]])
            s = float(np.std(c, ddof=1)) if len(c) > 1 else float("nan")
            each = ", ".join(f"{v:.1f}" for v in c)
            print(f"DAC on {name} at {step}: {np.mean(c):.1f} +- {s:.1f} (n={len(c)}; {each})")
    result["load_after"] = list(os.getloadavg())
    (out / "result.json").write_text(json.dumps(result, indent=1) + "\n")
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
