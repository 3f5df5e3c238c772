#!/usr/bin/env python
"""Env steps/s a learner collects from a fleet of 1, 2, 4 and 8 sim/actor pairs (`dac-launch actors:=N`), in
lockstep and free-running, side by side in one invocation:

- collection only: SAC with `updates_per_step:=0` (K=0: the learner receives, validates, stores and, in
  lockstep, acks every transition; no update), no warm-up (the actors sample the initial policy);
- with SAC training: K=1 update per transition after `--warmup` steps, a small net (`hidden:=[64,64]`,
  `batch_size:=64`; the paper's 256x256 would make the learner's updates the whole story).

The figure is the learner's own: transitions consumed from the first to the one that completes the budget
(`total_steps`, all pairs together), counted from the moment the last pair's first transition arrived (the
pairs start one after another; before that fewer pairs collect), over that time (its log line `... N in S s
after the last of K actor(s) joined`; the budget grows with the pairs, `--steps` + `--per-pair` each). Every
node has one torch thread; no evaluation, no checkpoints, no Rerun. Besides steps/s each run reports the CPU
seconds of all its processes per wall second (`cores`: how much of the machine the run used) and per 1000
steps (where the time goes; also by role, the learner, the sims and the actors, read from /proc while
the nodes run), and the per-actor split. `learner_collect_ms_per_transition`: the learner's CPU while it collects
(the window above, from its CPU readings, so its start-up and compile are left out) per transition consumed in
it: what a received transition costs the learner (free-running sims send batches, docs/ros.md "Batched
transport"). Run it with PYTHONPATH at another checkout (and its sim_node, learner_node) to measure that one's
nodes. Prints the CPU count and the load average before and after (other jobs on the machine share its cores).
Last line: one JSON object.

    .venv/bin/python benchmarks/speed/bench_fleet.py [--task Hopper-v5] [--steps 4000] [--train-steps 2000]
        [--per-pair 2000] [--pairs 1,2,4,8] [--modes lockstep,free]

Target: 4 free-running pairs collect at least 2.5x what one pair does.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import resource
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # benchmarks/: harness.py
from harness import print_machine  # noqa: E402

BIN = Path(sys.executable).parent
TICK = os.sysconf("SC_CLK_TCK")


class RoleCPU(threading.Thread):
    """CPU seconds of each node a launcher started, by role (learner, sim, actor), read from /proc every
    `period` s while it runs (the last reading of each process counts: up to `period` s of a node's last CPU
    time is missed)."""

    def __init__(self, launcher_pid: int, period: float = 0.25):
        super().__init__(daemon=True)
        self.pid, self.period, self.last, self.done = launcher_pid, period, {}, threading.Event()
        self.series: dict[str, list[tuple[float, float]]] = {}
        """Per process: (wall clock time, CPU seconds) of each reading."""

    def run(self) -> None:
        while not self.done.is_set():
            try:
                children = Path(f"/proc/{self.pid}/task/{self.pid}/children").read_text().split()
            except OSError:
                children = []
            for c in children:
                try:
                    stat = Path(f"/proc/{c}/stat").read_text().rsplit(")", 1)[1].split()
                    args = Path(f"/proc/{c}/cmdline").read_bytes().split(b"\0")
                except OSError:
                    continue
                node = next((a.decode()[len("__node:=") :] for a in args if a.startswith(b"__node:=")), None)
                # a zombie (exited, not yet reaped) has no command line: it keeps the role read before
                role = re.sub(r"\d+$", "", node) if node else self.last.get(c, ("other", 0.0))[0]
                self.last[c] = (role, (int(stat[11]) + int(stat[12])) / TICK)
                self.series.setdefault(c, []).append((time.time(), self.last[c][1]))
            self.done.wait(self.period)

    def cpu_between(self, role: str, start: float, end: float) -> float:
        """CPU seconds the processes of `role` spent from wall clock time `start` to `end` (readings
        interpolated)."""

        def at(series: list[tuple[float, float]], t: float) -> float:
            before = [(w, c) for w, c in series if w <= t]
            after = [(w, c) for w, c in series if w >= t]
            if not before:
                return 0.0
            if not after:
                return before[-1][1]
            (w0, c0), (w1, c1) = before[-1], after[0]
            return c0 if w1 == w0 else c0 + (c1 - c0) * (t - w0) / (w1 - w0)

        return sum(at(s, end) - at(s, start) for pid, s in self.series.items() if self.last[pid][0] == role)

    def by_role(self) -> dict[str, float]:
        out: dict[str, float] = {}
        for role, cpu in self.last.values():
            out[role] = out.get(role, 0.0) + cpu
        return out


def run_fleet(task: str, steps: int, pairs: int, mode: str, train: bool, warmup: int, domain: int, out: Path) -> dict:
    """One `dac-launch actors:=pairs` run to the end; the learner's collection rate and the run's CPU use."""
    params = {
        "task": task,
        "algorithm": "sac",
        "seed": 0,
        "total_steps": steps,
        "mode": mode,
        "threads": 1,
        "device": "cpu",
        "eval_episodes": 0,
        "checkpoint_dir": "",
        "results": "",
        "rerun": "none",
        "status_period": 1.0,
    }
    if train:
        params.update(warmup_steps=warmup, updates_per_step=1, hidden="[64,64]", batch_size=64)
    else:
        params.update(warmup_steps=0, updates_per_step=0)
    name = f"{mode}_{'train' if train else 'collect'}_{pairs}"
    args = [f"{k}:={v}" for k, v in params.items()] + [
        f"domain_id:={domain}",
        f"output:={out / name}",
        f"run_id:={name}",
        f"actors:={pairs}",
        "progress:=0",
    ]
    cpu0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.monotonic()
    proc = subprocess.Popen([str(BIN / "dac-launch"), *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    roles = RoleCPU(proc.pid)
    roles.start()
    stdout, stderr = proc.communicate(timeout=900)
    roles.done.set()
    roles.join()
    run = subprocess.CompletedProcess(proc.args, proc.returncode, stdout, stderr)
    wall = time.monotonic() - t0
    cpu1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    m = re.search(
        r"\[learner\]: collected (\d+) transitions in ([\d.]+) s .*; (\d+) in ([\d.]+) s after the last "
        r"of (\d+) actor",
        run.stdout,
    )
    if run.returncode != 0 or m is None:
        raise RuntimeError(f"dac-launch {name} failed ({run.returncode}):\n{run.stdout[-3000:]}{run.stderr[-2000:]}")
    n, seconds = int(m.group(1)), float(m.group(2))
    after, window, joined = int(m.group(3)), float(m.group(4)), int(m.group(5))
    stamp = re.search(r"\[learner\] \[INFO\] \[([\d.]+)\] \[learner\]: collected", run.stdout)
    learner_window = roles.cpu_between("learner", float(stamp.group(1)) - window, float(stamp.group(1)))
    split = dict(re.findall(r"(actor\d+) (\d+) \(seq", run.stdout))
    updates = re.search(r"\[learner\]: done: \d+ transitions, (\d+) updates", run.stdout)
    cpu = (cpu1.ru_utime + cpu1.ru_stime) - (cpu0.ru_utime + cpu0.ru_stime)  # every node the launcher waited for
    return {
        "pairs": pairs,
        "mode": mode,
        "train": train,
        "steps_per_s": round(after / max(window, 1e-9), 1),
        "window_steps": after,
        "window_s": round(window, 2),
        "actors_joined": joined,
        "first_to_last_steps_per_s": round((n - 1) / seconds, 1),
        "collect_s": round(seconds, 2),
        "wall_s": round(wall, 1),
        "cpu_s": round(cpu, 1),
        "cores": round(cpu / wall, 2),
        "cpu_ms_per_step": round(1000 * cpu / n, 2),
        "updates": int(updates.group(1)) if updates else -1,
        "learner_collect_ms_per_transition": round(1000 * learner_window / max(after, 1), 3),
        "cpu_ms_per_step_by_role": {k: round(1000 * v / n, 2) for k, v in sorted(roles.by_role().items())},
        "per_actor": {k: int(v) for k, v in sorted(split.items())},
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--task", default="Hopper-v5")
    p.add_argument("--steps", type=int, default=3000, help="budget of the collection-only runs, plus --per-pair")
    p.add_argument("--train-steps", type=int, default=1500, help="budget of the training runs, plus --per-pair")
    p.add_argument("--per-pair", type=int, default=2000, help="steps added to a budget per pair (start-up)")
    p.add_argument("--warmup", type=int, default=500, help="warm-up steps of the training runs")
    p.add_argument("--pairs", default="1,2,4,8")
    p.add_argument("--modes", default="lockstep,free")
    p.add_argument("--no-train", action="store_true", help="collection only")
    p.add_argument("--domain-id", type=int, default=0, help="ROS_DOMAIN_ID (0: one derived from the pid)")
    a = p.parse_args(argv)
    from dac_ros.ros.node_main import ros_environment

    ros_environment()
    domain = a.domain_id or (os.getpid() % 100 + 1)
    pairs = [int(x) for x in a.pairs.split(",")]
    modes = a.modes.split(",")
    info = print_machine()
    load_before = os.getloadavg()
    print(
        f"{os.cpu_count()} CPUs, load average {load_before[0]:.2f} {load_before[1]:.2f} {load_before[2]:.2f}; "
        f"{a.task}, 1 torch thread per node, ROS_DOMAIN_ID {domain}",
        flush=True,
    )
    results = []
    with tempfile.TemporaryDirectory() as tmp:
        for train in [False] if a.no_train else [False, True]:
            for mode in modes:
                for n in pairs:
                    steps = (a.train_steps if train else a.steps) + a.per_pair * n
                    r = run_fleet(a.task, steps, n, mode, train, a.warmup, domain, Path(tmp))
                    r["load_average"] = round(os.getloadavg()[0], 2)
                    results.append(r)
                    print(
                        f"{'train' if train else 'collect':7s} {mode:8s} {n} pair(s): {r['steps_per_s']:7.1f} "
                        f"steps/s ({r['window_steps']} in {r['window_s']:.1f} s with all {r['actors_joined']} "
                        f"joined, budget {steps}; run {r['wall_s']:.0f} s, {r['cores']:.2f} "
                        f"cores, {r['cpu_ms_per_step']:.2f} CPU ms/step {r['cpu_ms_per_step_by_role']}, learner "
                        f"{r['learner_collect_ms_per_transition']:.3f} CPU ms per transition while collecting, "
                        f"{r['updates']} updates; per actor "
                        f"{r['per_actor']}; load {r['load_average']:.2f})",
                        flush=True,
                    )
    load_after = os.getloadavg()
    print(f"load average after: {load_after[0]:.2f} {load_after[1]:.2f} {load_after[2]:.2f}")

    def rate(mode: str, train: bool, n: int) -> float | None:
        return next(
            (r["steps_per_s"] for r in results if (r["mode"], r["train"], r["pairs"]) == (mode, train, n)), None
        )

    speedups = {}
    for train in (False, True):
        for mode in modes:
            base = rate(mode, train, 1)
            for n in pairs:
                if base and rate(mode, train, n) is not None and n != 1:
                    speedups[f"{'train' if train else 'collect'}_{mode}_{n}x"] = round(rate(mode, train, n) / base, 2)
    for k, v in speedups.items():
        print(f"speed-up {k}: {v:.2f}")
    target = speedups.get("collect_free_4x")
    summary = {
        "task": a.task,
        "cpus": os.cpu_count(),
        "load_average_before": [round(x, 2) for x in load_before],
        "load_average_after": [round(x, 2) for x in load_after],
        "steps": a.steps,
        "train_steps": a.train_steps,
        "per_pair": a.per_pair,
        "train_net": "64x64, batch 64, K=1",
        "runs": results,
        "speedups": speedups,
        "targets_met": {"free_4_pairs>=2.5x": target is not None and target >= 2.5},
        "machine": info,
    }
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
