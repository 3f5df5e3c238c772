"""The robot path learning InvertedPendulum-v5 or Hopper-v5 (docs/robot.md, "Measured"): the stand-in robot at
50 Hz, the bridge, the actor and a learner (SAC unless --algorithm), through `dac-launch robot:=`, free-running.
Prints the evaluation rows (deterministic episodes run on the stand-in robot by the bridge, true return), the
bridge's statistics line (transitions, stale, late, dropped, resets, answer latency) and, from a probe node in this
process, where each answer's time goes (docs/robot.md, "Where the answer's time goes").

The probe reads /dac/observation, /dac/action, /dac/transitions and /dac/policy with each message's DDS source
timestamp (the publisher's clock at publish; one host, one clock), so its own scheduling does not enter; the
bridge writes its own times per request ($DAC_ROBOT_TIMING: tick, request published, answer handled). Per answer:
- bridge_publish: the bridge's tick to its Observation's publish;
- actor: the Observation's publish to the Action's publish (delivery, the actor's queue, the forward pass);
- return: the Action's publish to the bridge's handling of it (delivery, the bridge's queue);
- weights: answers with a /dac/policy message published while the actor was answering, against the others;
- late: answers the bridge handled past the deadline (the hold went out).
It also times the actor's forward pass in this process (PolicyActor.act), wall and CPU time. `--nice N` sets the
niceness of the bridge's, the actor's and the stand-in's threads (as root), to test what CPU priority changes.

    source scripts/env.sh && python benchmarks/speed/bench_robot.py [--task hopper] [--steps 8000]
        [--algorithm dac --demos bags/hopper] [--deadline 0.015] [--nice -10] [--no-probe] [--out runs/bench_robot]
The last line is one JSON object (also written to <out>/bench.json).
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import re
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import yaml

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # benchmarks/: harness.py
from harness import print_machine  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
CONFIGS = {
    "inverted_pendulum": ROOT / "dac_ros" / "robot" / "configs" / "standin_inverted_pendulum.yaml",
    "hopper": ROOT / "dac_ros" / "robot" / "configs" / "standin_hopper.yaml",
}


def percentiles(values) -> dict:
    v = np.asarray(values, np.float64) * 1e3
    if v.size == 0:
        return {"n": 0}
    out = {"n": int(v.size), "mean": round(float(v.mean()), 2)}
    for q in (50, 90, 99):
        out[f"p{q}"] = round(float(np.percentile(v, q)), 2)
    out["max"] = round(float(v.max()), 2)
    return out


def ms(p: dict) -> str:
    if not p.get("n"):
        return "none"
    return f"{p['p50']:.2f} median, {p['p90']:.2f} p90, {p['p99']:.2f} p99, {p['max']:.1f} max ms (n={p['n']})"


class Probe:
    """Reads the run's step topics with their DDS source timestamps (a thread of its own, its own context)."""

    def __init__(self, domain: int):
        import rclpy
        from dac_msgs.msg import Action, Observation, PolicyWeights, Transition
        from rclpy.executors import SingleThreadedExecutor

        from dac_ros.ros import topics

        self.rclpy = rclpy
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain)
        self.node = rclpy.create_node("bench_robot_probe", context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.obs: dict[int, tuple[int, int, bool, bool]] = {}  # seq: (published ns, header stamp ns, warmup, eval)
        self.act: dict[int, tuple[int, int]] = {}  # seq: (published ns, received here ns)
        self.version: dict[int, int] = {}  # header stamp ns: the transition's policy version
        self.policy: list[int] = []  # published ns of each /dac/policy message
        self.node.create_subscription(Observation, topics.OBSERVATION, self.on_obs, topics.STEP_QOS)
        self.node.create_subscription(Action, topics.ACTION, self.on_act, topics.STEP_QOS)
        self.node.create_subscription(Transition, topics.TRANSITIONS, self.on_transition, topics.TRANSITIONS_QOS)
        self.node.create_subscription(PolicyWeights, topics.POLICY, self.on_policy, topics.POLICY_SUB_QOS)
        self.stop = False
        self.thread = threading.Thread(target=self.spin, daemon=True)
        self.thread.start()

    def spin(self) -> None:
        while not self.stop:
            self.executor.spin_once(timeout_sec=0.1)

    def on_obs(self, msg, info) -> None:
        stamp = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
        self.obs[msg.seq] = (info["source_timestamp"], stamp, msg.warmup, msg.evaluation)

    def on_act(self, msg, info) -> None:
        self.act.setdefault(msg.seq, (info["source_timestamp"], info["received_timestamp"]))

    def on_transition(self, msg, info) -> None:
        self.version[msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec] = msg.policy_version

    def on_policy(self, msg, info) -> None:
        self.policy.append(info["source_timestamp"])

    def close(self) -> None:
        self.stop = True
        self.thread.join(5)
        self.node.destroy_node()
        self.rclpy.try_shutdown(context=self.context)

    def breakdown(self, timing: Path, deadline: float) -> dict:
        """Per request, joined by seq with the bridge's own times ($DAC_ROBOT_TIMING), on one clock: the bridge's
        tick -> its request published (the bridge) -> the Action published (the actor: delivery to it, its
        queue, the forward pass) -> the answer handled by the bridge (the return: delivery to the bridge and its
        queue). Percentiles of each part, for the answers in time and the late ones. (This probe's own receive
        times are not used: its process waits for a core like the others.)"""
        if not timing.exists():
            return {}
        rows = np.atleast_1d(np.genfromtxt(timing, delimiter=",", names=True))
        names = ("bridge_publish", "actor", "return", "total")
        parts: dict[str, dict[str, list[float]]] = {"in_time": {n: [] for n in names}, "late": {n: [] for n in names}}
        largest: dict[str, int] = {}
        for r in rows:
            seq = int(r["seq"])
            if seq not in self.act or seq not in self.obs or np.isnan(r["answered"]) or np.isnan(r["published"]):
                continue
            act_pub = self.act[seq][0] * 1e-9
            values = (
                r["published"] - r["tick"],
                act_pub - self.obs[seq][0] * 1e-9,
                r["answered"] - act_pub,
                r["answered"] - r["tick"],
            )
            kind = "late" if values[-1] > deadline else "in_time"
            for name, v in zip(names, values, strict=True):
                parts[kind][name].append(v)
            if kind == "late":
                worst = names[int(np.argmax(values[:-1]))]
                largest[worst] = largest.get(worst, 0) + 1
        out: dict = {k: {n: percentiles(v) for n, v in d.items()} for k, d in parts.items()}
        out["late_largest_part"] = largest
        return out

    def summary(self, period: float, deadline: float) -> dict:
        seqs = sorted(self.obs)
        if not seqs:
            return {}
        pub = np.array([self.obs[s][0] for s in seqs], np.int64)
        intervals = np.diff(pub) * 1e-9  # between the bridge's requests (ticks with a request)
        policy = np.array(sorted(self.policy), np.int64)
        actor, actor_w, actor_nw, late_actor, age = [], [], [], [], []
        late = answered_train = 0
        for s in seqs:
            published, stamp, warmup, evaluation = self.obs[s]
            age.append((published - stamp) * 1e-9)
            if s not in self.act:
                continue
            dt = (self.act[s][0] - published) * 1e-9
            actor.append(dt)
            n_weights = int(np.searchsorted(policy, self.act[s][0]) - np.searchsorted(policy, published - 2_000_000))
            (actor_w if n_weights else actor_nw).append(dt)
            if warmup or evaluation or stamp not in self.version:
                continue
            answered_train += 1
            if self.version[stamp] == 0:
                late += 1
                late_actor.append(dt)
        late_actor = np.asarray(late_actor)
        return {
            "requests": len(seqs),
            "answered": len(actor),
            "request_intervals": percentiles(intervals),
            "request_intervals_over_1.5_periods": int((intervals > 1.5 * period).sum()),
            "observation_age_at_publish": percentiles(age),
            "actor": percentiles(actor),
            "actor_with_weights_in_flight": percentiles(actor_w),
            "actor_without_weights": percentiles(actor_nw),
            "weights_messages": len(policy),
            "trained_steps_seen": answered_train,
            "late_seen": late,
            "late_with_actor_past_deadline": int((late_actor > deadline).sum()),
            "late_actor": percentiles(late_actor),
        }


def forward_timing(task: str, hidden: list[int], n: int = 2000) -> dict:
    """PolicyActor.act (a sample, one observation) in this process, one thread, as the actor node runs it."""
    import torch

    from dac_ros.envs import env_spec
    from dac_ros.run.actor import POLICY_KINDS, PolicyActor, build_policy

    torch.set_num_threads(1)
    spec = env_spec(task)
    actor = PolicyActor(spec)
    arch = {"kind": "TanhGaussianPolicy", "hidden": hidden}
    cls = POLICY_KINDS[arch["kind"]]
    actor.policy = build_policy(cls, arch, spec.obs_dim, spec.act_dim, spec.action_low, spec.action_high, "bench")
    obs = np.zeros(spec.obs_dim, np.float32)
    wall, cpu = [], []
    for _ in range(n):
        t, c = time.perf_counter(), time.thread_time()
        actor.act(obs)
        wall.append(time.perf_counter() - t)
        cpu.append(time.thread_time() - c)
    return {"wall": percentiles(wall[n // 10 :]), "cpu": percentiles(cpu[n // 10 :])}


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--task", choices=sorted(CONFIGS), default="inverted_pendulum", help="the stand-in robot's task")
    p.add_argument("--algorithm", default="sac")
    p.add_argument("--demos", default="", help="demonstration bag (dac, ddpgfd, ...)")
    p.add_argument("--steps", type=int, default=8000)
    p.add_argument("--hidden", type=int, default=64, help="width of the two hidden layers (Table 1: 256)")
    p.add_argument("--warmup", type=int, default=1000)
    p.add_argument("--eval-interval", type=int, default=4000)
    p.add_argument("--eval-episodes", type=int, default=2)
    p.add_argument("--deadline", type=float, default=0.0, help="action.deadline in s (0: the YAML's)")
    p.add_argument(
        "--reward-delay",
        type=int,
        default=10,
        help="the run's reward_delay (10: the delayed-reward protocol, the runs' default; 1: the reward as it comes)",
    )
    p.add_argument(
        "--timer",
        action="store_true",
        help="step on the bridge's wall-clock timer instead of on each JointState (drops the YAML's tick_on)",
    )
    p.add_argument("--no-probe", action="store_true", help="no probe node (its readers add a little DDS work)")
    p.add_argument(
        "--nice",
        type=int,
        default=None,
        help="set the niceness of every thread of the bridge, the actor and the stand-in to this (e.g. -10, as "
        "root): the control path ahead of the learner and the machine's other work",
    )
    p.add_argument("--out", default=f"runs/bench_robot_{time.strftime('%Y%m%d-%H%M%S')}")
    a = p.parse_args()
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    from dac_ros.robot import load_config

    raw = yaml.safe_load(CONFIGS[a.task].read_text())
    if a.deadline:
        raw.setdefault("action", {})["deadline"] = a.deadline
    if a.timer:
        raw.pop("tick_on", None)
    config = out / "robot.yaml"
    config.write_text(yaml.safe_dump(raw, sort_keys=False))
    cfg = load_config(config)
    hidden = [a.hidden, a.hidden]
    result: dict = {
        "nice": a.nice,
        "task": cfg.task,
        "algorithm": a.algorithm,
        "steps": a.steps,
        "hidden": [a.hidden, a.hidden],
        "rate_hz": cfg.rate_hz,
        "deadline_ms": cfg.action.deadline * 1e3,
        "tick_on": cfg.tick_on or "timer",
        "reward_delay": a.reward_delay,
        "machine": print_machine(),
        "load_before": list(os.getloadavg()),
    }
    from dac_ros.ros.launch import claim_domain

    domain, _lock = claim_domain(None, 41)  # held until this process exits: dac-launch runs in it as ours
    timing = (out / "bridge_timing.csv").resolve()
    env = {**os.environ, "ROS_DOMAIN_ID": str(domain), "DAC_ROBOT_TIMING": str(timing)}
    args = [
        f"robot:={config}",
        f"algorithm:={a.algorithm}",
        *([f"demos:={a.demos}"] if a.demos else []),
        f"total_steps:={a.steps}",
        f"reward_delay:={a.reward_delay}",
        f"warmup_steps:={a.warmup}",
        f"eval_interval:={a.eval_interval}",
        f"eval_episodes:={a.eval_episodes}",
        f"hidden:=[{','.join(map(str, hidden))}]",
        "compile:=false",
        "rerun:=none",
        "progress:=30",
        f"output:={out}",
    ]
    probe = None
    if not a.no_probe:
        from dac_ros.ros.node_main import ros_environment

        ros_environment()
        probe = Probe(domain)
    t = time.monotonic()
    launch = subprocess.Popen(
        [str(Path(sys.executable).parent / "dac-launch"), *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env=env,
    )
    if a.nice is not None:
        threading.Thread(target=renice_control_path, args=(launch, a.nice, result), daemon=True).start()
    text, _ = launch.communicate()
    proc = subprocess.CompletedProcess(launch.args, launch.returncode, text, "")
    seconds = time.monotonic() - t
    result["load_after"] = list(os.getloadavg())
    text = proc.stdout + proc.stderr
    (out / "bench.log").write_text(text)
    print(f"dac-launch exit code {proc.returncode} in {seconds:.0f} s ({a.steps} steps), ROS_DOMAIN_ID {domain}")
    print(f"load average before {result['load_before']}, after {result['load_after']}")
    for line in text.splitlines():
        if re.search(r"bridge done:|\[learner\].*(done:|collected)", line):
            print(line)
            if "bridge done:" in line:
                result["bridge"] = line.split("bridge done: ", 1)[1]
    results = out / "results.csv"
    result["evaluations"] = []
    if results.exists():
        for row in csv.DictReader(results.open()):
            result["evaluations"].append([int(row["env_step"]), float(row["mean_return"]), float(row["std_return"])])
            print(
                f"evaluation at step {row['env_step']}: return {float(row['mean_return']):.1f} "
                f"+- {float(row['std_return']):.1f}"
            )
    if probe is not None:
        probe.close()
        s = probe.summary(cfg.period, cfg.action.deadline)
        result["probe"] = s
        if s:
            print(f"probe: {s['requests']} requests, {s['answered']} answers seen")
            print(
                f"  intervals between the bridge's requests: {ms(s['request_intervals'])}; "
                f"{s['request_intervals_over_1.5_periods']} over 1.5 periods (resets and pauses included)"
            )
            print(f"  observation age at the request's publish: {ms(s['observation_age_at_publish'])}")
            print(f"  actor (Observation published -> Action published): {ms(s['actor'])}")
            print(f"    with a /dac/policy message in flight: {ms(s['actor_with_weights_in_flight'])}")
            print(f"    without: {ms(s['actor_without_weights'])}")
            print(
                f"  late (version 0 after warm-up): {s['late_seen']} of {s['trained_steps_seen']} training steps; "
                f"{s['late_with_actor_past_deadline']} of them with the actor past the deadline; "
                f"the actor on late ones: {ms(s['late_actor'])}"
            )
            print(f"  {s['weights_messages']} /dac/policy messages")
        b = probe.breakdown(timing, cfg.action.deadline)
        result["breakdown"] = b
        for kind in ("in_time", "late"):
            for name, v in b.get(kind, {}).items():
                print(f"  {kind} answers, {name}: {ms(v)}")
        if b:
            print(f"  late answers by their largest part: {b['late_largest_part']}")
    result["forward"] = forward_timing(cfg.task, hidden)
    print(f"PolicyActor.act in this process, one thread: wall {ms(result['forward']['wall'])}")
    print(f"  its CPU time (the rest of the wall time is waiting for a core): {ms(result['forward']['cpu'])}")
    (out / "bench.json").write_text(json.dumps(result, indent=1) + "\n")
    print(json.dumps(result))
    return proc.returncode


CONTROL_PATH = ("robot_bridge", "actor_node", "standin_robot")


def renice_control_path(launch: subprocess.Popen, nice: int, result: dict) -> None:
    """Every thread of dac-launch's bridge, actor and stand-in processes at niceness `nice` (threads are
    scheduled one by one: each thread id is set; the scan repeats for threads started later)."""
    done: set[int] = set()
    while launch.poll() is None:
        for pid in descendants(launch.pid):
            try:
                cmdline = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
            except OSError:
                continue
            if not any(name in cmdline for name in CONTROL_PATH):
                continue
            for task in Path(f"/proc/{pid}/task").glob("*"):
                tid = int(task.name)
                if tid not in done:
                    try:
                        os.setpriority(os.PRIO_PROCESS, tid, nice)
                        done.add(tid)
                    except OSError as e:
                        result.setdefault("renice_errors", []).append(f"{tid}: {e}")
        result["reniced_threads"] = len(done)
        time.sleep(2.0)


def descendants(root: int) -> list[int]:
    children: dict[int, list[int]] = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        children.setdefault(int(fields[1]), []).append(int(stat.parent.name))
    out, todo = [], [root]
    while todo:
        for c in children.get(todo.pop(), []):
            out.append(c)
            todo.append(c)
    return out


if __name__ == "__main__":
    sys.exit(main())
