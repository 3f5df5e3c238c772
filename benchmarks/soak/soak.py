#!/usr/bin/env python
"""The long soak: one DAC run (Hopper-v5, lockstep) three ways, and what each must show.

Phases (`--phases dds,inproc,kill`, run one after another, one process tree at a time):
- dds: `ros2 launch dac_ros train ...` (the launcher; sim, actor and learner over DDS, lockstep);
- inproc: `dac-train ...` (InProcessTrainer) with the same seed and settings, one torch thread;
- kill: the same run over DDS with the three nodes started one by one (as tests/test_faults.py does), the
  learner, then the sim, then the actor SIGKILLed once (at 25%, 50%, 75% of the steps, on the learner's
  consumed count from its Status) and started again with the same parameters.

Checks (written to `<out>/summary.json`, printed at the end):
- every DDS run: the learner's `done:` line says 0 missing and, per actor, `n (seq lo..hi)` with n = hi-lo+1
  (each seq once: nothing lost, nothing trained twice), total_steps consumed, 0 past the budget; every
  evaluation row of the schedule in results.csv once;
- dds against inproc: the evaluation rows equal row by row (env step, policy version, each episode's return;
  lockstep over DDS reproduces the in-process trainer, docs/ros.md "Lockstep protocol");
- kill: the restarted learner resumed from its checkpoint at c and consumed seqs c..total-1 (its predecessor's
  checkpoint held 0..c-1, with 0 gaps in its last Status), every row once.

A phase whose `<out>/<phase>/phase.json` exists is skipped (its summary is read back); a phase cut short
resumes from its checkpoints when run again (the dds phase through the launcher's resume; then it need not be
bit-identical to inproc, which summary.json says). Small networks by default so that 200k steps fit on one
core of a shared machine:

    .venv/bin/python benchmarks/soak/soak.py --steps 200000 --out benchmarks/results/soak
    .venv/bin/python benchmarks/soak/soak.py --steps 3000 --out /tmp/soak_small      # an end-to-end check
"""

from __future__ import annotations

import argparse
import csv
import fcntl
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # benchmarks/: harness.py
from harness import machine  # noqa: E402

BIN = Path(sys.executable).parent
DOMAIN_LOCKS = Path(tempfile.gettempdir()) / "dac_ros_domains"  # shared with tests/conftest.py and dac-launch
PHASES = ("dds", "inproc", "kill")
KILLS = (("learner", 0.25), ("sim", 0.50), ("actor", 0.75))
"""Which node is SIGKILLed in the kill phase, at which fraction of the steps (the learner's consumed count)."""
DONE_RE = re.compile(
    r"done: (\d+) transitions, (\d+) updates, policy v(\d+) in ([\d.]+) s; (\d+) rejected, (\d+) "
    r"missing; consumed per actor: (.*); (\d+) past the budget"
)


def settings(a) -> dict:
    """The run's parameters (RunConfig + DACConfig fields), the same for every phase."""
    interval = a.eval_interval if a.steps >= 3 * a.eval_interval else max(1, a.steps // 3)
    p = {
        "task": a.task,
        "algorithm": "dac",
        "seed": a.seed,
        "total_steps": a.steps,
        "eval_interval": interval,
        "eval_episodes": a.eval_episodes,
        "demos": str(ROOT / a.demos),
        "hidden": a.hidden,
        "disc_hidden": a.hidden,
        "rnd_hidden": a.hidden,
        "batch_size": a.batch_size,
        "checkpoint_interval": min(10_000, max(100, a.steps // 10)),
    }
    for kv in a.set:
        k, _, v = kv.partition("=")
        if not k or not v:
            raise SystemExit(f"soak.py: --set {kv!r}: expected FIELD=VALUE")
        p[k] = v
    return p


def ros(v) -> str:
    return "[" + ",".join(str(x) for x in v) + "]" if isinstance(v, list | tuple) else str(v)


def schedule(p: dict) -> list[int]:
    steps, interval = int(p["total_steps"]), int(p["eval_interval"])
    out = list(range(interval, steps + 1, interval))
    return out if out and out[-1] == steps else [*out, steps]


# ---- checks ----------------------------------------------------------------------------------------------
def done_line(log: str) -> dict | None:
    """The learner's `done:` line, parsed (None: it has none)."""
    matches = list(DONE_RE.finditer(log))
    if not matches:
        return None
    m = matches[-1]
    per_actor = {
        a: {"n": int(n), "first": int(lo), "last": int(hi)}
        for a, n, lo, hi in re.findall(r"(\S+) (\d+) \(seq (\d+)\.\.(\d+)\)", m.group(7))
    }
    return {
        "line": m.group(0),
        "transitions": int(m.group(1)),
        "updates": int(m.group(2)),
        "policy_version": int(m.group(3)),
        "seconds": float(m.group(4)),
        "rejected": int(m.group(5)),
        "missing": int(m.group(6)),
        "per_actor": per_actor,
        "past_budget": int(m.group(8)),
    }


def results_rows(path: Path) -> list[dict]:
    if not path.exists():
        return []
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def check_rows(rows: list[dict], expected: list[int]) -> dict:
    steps = [int(r["env_step"]) for r in rows]
    return {
        "steps": steps,
        "ok": sorted(steps) == expected and len(set(steps)) == len(steps),
        "missing": sorted(set(expected) - set(steps)),
        "duplicated": sorted({s for s in steps if steps.count(s) > 1}),
    }


def check_done(done: dict | None, total: int, first_seq: int = 0) -> dict:
    """Nothing lost, nothing trained twice: `total` transitions, 0 missing, each actor's seqs contiguous."""
    if done is None:
        return {"ok": False, "why": "no done line"}
    contiguous = all(v["n"] == v["last"] - v["first"] + 1 for v in done["per_actor"].values())
    ok = (
        done["transitions"] == total
        and done["missing"] == 0
        and contiguous
        and done["past_budget"] == 0
        and done["per_actor"].get("actor0", {}).get("first") == first_seq
        and done["per_actor"].get("actor0", {}).get("last") == total - 1
    )
    return {"ok": ok, "contiguous": contiguous, "missing": done["missing"], "past_budget": done["past_budget"]}


def compare_rows(a: list[dict], b: list[dict]) -> dict:
    """Row by row: env step, policy version and every episode's return equal."""
    diffs, max_diff = [], 0.0
    for ra, rb in zip(a, b):
        ea, eb = json.loads(ra["returns"]), json.loads(rb["returns"])
        d = max((abs(x - y) for x, y in zip(ea, eb)), default=0.0)
        max_diff = max(max_diff, d)
        if (ra["env_step"], ra["policy_version"]) != (rb["env_step"], rb["policy_version"]) or ea != eb:
            diffs.append(
                {
                    "env_step": ra["env_step"],
                    "dds": [ra["policy_version"], ra["mean_return"]],
                    "inproc": [rb["policy_version"], rb["mean_return"]],
                    "max_return_diff": d,
                }
            )
    return {
        "ok": len(a) == len(b) and not diffs and len(a) > 0,
        "rows": [len(a), len(b)],
        "differing": diffs[:10],
        "max_return_diff": max_diff,
    }


def tail(path: Path, n: int = 6) -> list[str]:
    return path.read_text(errors="replace").splitlines()[-n:] if path.exists() else []


# ---- phases ----------------------------------------------------------------------------------------------
def claim_domain() -> tuple[int, object]:
    """A ROS_DOMAIN_ID (1..100) no other run on this host holds (the lock files of tests/conftest.py)."""
    DOMAIN_LOCKS.mkdir(exist_ok=True)
    for k in range(100):
        domain = 1 + (os.getpid() + k) % 100
        f = open(DOMAIN_LOCKS / f"{domain}.lock", "w")
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
            return domain, f
        except OSError:
            f.close()
    raise SystemExit("soak.py: no free ROS_DOMAIN_ID in 1..100")


def phase_dds(a, p: dict, out: Path) -> dict:
    run = out / "run"
    args = [f"{k}:={ros(v)}" for k, v in p.items()] + [
        "threads:=1",
        "rerun:=none",
        f"output:={run}",
        f"run_id:={a.run_id}_dds",
        "progress:=60",
    ]
    resumed = (run / "checkpoints").exists()
    t0 = time.monotonic()
    if a.collect:  # the launch ran to its end under a runner that did not see it end: read its files
        code, wall, resumed = launch_exit_code(out / "launch.log"), log_span(run / "logs" / "learner.log"), None
    else:
        with open(out / "launch.log", "a") as log:
            code = subprocess.call(
                [str(BIN / "ros2"), "launch", "dac_ros", "train", *args],
                stdout=log,
                stderr=subprocess.STDOUT,
                env=dict(os.environ, DAC_ROS2_SHIM="1"),
            )
        wall = time.monotonic() - t0
    learner_log = (run / "logs" / "learner.log").read_text(errors="replace") if (run / "logs").exists() else ""
    done = done_line(learner_log)
    rows = results_rows(run / "results.csv")
    return {
        "exit_code": code,
        "wall_s": None if wall is None else round(wall, 1),
        "resumed": resumed,
        "collected": a.collect,
        "command": ["ros2", "launch", "dac_ros", "train", *args],
        "done": done,
        "done_check": check_done(done, a.steps),
        "rows_check": check_rows(rows, schedule(p)),
        "results": str(run / "results.csv"),
        "log_tails": {n: tail(run / "logs" / f"{n}.log") for n in ("learner", "sim", "actor")}
        | {"launch": tail(out / "launch.log", 12)},
    }


def launch_exit_code(log: Path) -> int | None:
    """The launcher's own last `[launch] exit code N` line (None: it did not end)."""
    codes = re.findall(r"^\[launch\] exit code (-?\d+)$", log.read_text(errors="replace"), re.M) if log.exists() else []
    return int(codes[-1]) if codes else None


def log_span(log: Path) -> float | None:
    """Seconds from the first to the last ROS log stamp (`[INFO] [<epoch>]`) of a node's log."""
    stamps = re.findall(r"\] \[(\d{9,}\.\d+)\]", log.read_text(errors="replace")) if log.exists() else []
    return round(float(stamps[-1]) - float(stamps[0]), 1) if len(stamps) > 1 else None


def phase_inproc(a, p: dict, out: Path) -> dict:
    cmd = [
        str(BIN / "dac-train"),
        "--task",
        p["task"],
        "--algorithm",
        "dac",
        "--seed",
        str(p["seed"]),
        "--steps",
        str(p["total_steps"]),
        "--eval-interval",
        str(p["eval_interval"]),
        "--eval-episodes",
        str(p["eval_episodes"]),
        "--demos",
        p["demos"],
        "--results",
        str(out / "results.csv"),
        "--checkpoint-dir",
        str(out / "checkpoints"),
        "--checkpoint-interval",
        str(p["checkpoint_interval"]),
        "--threads",
        "1",
        "--set",
    ] + [f"{k}={ros(v)}" for k, v in p.items() if k in ALGO_FIELDS]
    resumed = (out / "checkpoints").exists()
    t0 = time.monotonic()
    with open(out / "train.log", "a") as log:
        code = subprocess.call(cmd, stdout=log, stderr=subprocess.STDOUT)
    wall = time.monotonic() - t0
    rows = results_rows(out / "results.csv")
    return {
        "exit_code": code,
        "wall_s": round(wall, 1),
        "resumed": resumed,
        "command": ["dac-train", *cmd[1:]],
        "rows_check": check_rows(rows, schedule(p)),
        "results": str(out / "results.csv"),
        "log_tails": {"dac-train": tail(out / "train.log", 12)},
    }


ALGO_FIELDS = ("hidden", "disc_hidden", "rnd_hidden", "batch_size", "warmup_steps", "rnd_epochs")


class Watch:
    """An rclpy node in the run's domain: the latest Status of every node."""

    def __init__(self, domain: int):
        import rclpy
        from dac_msgs.msg import Status
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor

        from dac_ros.ros import topics

        self.rclpy, self.context = rclpy, Context()
        rclpy.init(context=self.context, domain_id=domain)
        self.node = rclpy.create_node("soak_watch", context=self.context)
        self.status: dict = {}
        self.node.create_subscription(
            Status, topics.STATUS, lambda m: self.status.__setitem__(m.node, m), topics.STATUS_SUB_QOS
        )
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def get(self, node: str, field: str, default=0):
        s = self.status.get(node)
        return getattr(s, field) if s is not None else default

    def spin(self, seconds: float) -> None:
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.1)

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        self.rclpy.try_shutdown(context=self.context)


class Node:
    """One node process (a venv console script), in its own process group, its output appended to a log."""

    def __init__(self, name: str, executable: str, params: dict, log: Path, env: dict):
        self.name, self.log_path = name, log
        self.cmd = [str(BIN / executable), "--ros-args"]
        for k, v in params.items():
            self.cmd += ["-p", f"{k}:={ros(v)}"]
        self.cmd += ["-r", f"__node:={name}"]
        self.env, self.proc = env, None

    def start(self) -> Node:
        self._log = open(self.log_path, "a")
        self.proc = subprocess.Popen(
            self.cmd, stdout=self._log, stderr=subprocess.STDOUT, env=self.env, start_new_session=True
        )
        return self

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def kill(self, sig: int = signal.SIGKILL) -> None:
        if self.alive():
            try:
                os.killpg(self.proc.pid, sig)
            except ProcessLookupError:
                pass

    def stop(self) -> None:
        if self.alive():
            self.kill(signal.SIGINT)
            try:
                self.proc.wait(15)
            except subprocess.TimeoutExpired:
                self.kill(signal.SIGKILL)
                self.proc.wait(5)


def phase_kill(a, p: dict, out: Path) -> dict:
    domain, lock = claim_domain()
    run_id = f"{a.run_id}_kill"
    params = {
        **p,
        "threads": 1,
        "rerun": "none",
        "run_id": run_id,
        "checkpoint_dir": str(out / "checkpoints"),
        "results": str(out / "results.csv"),
        "status_period": 1.0,
    }
    env = dict(
        os.environ,
        ROS_DOMAIN_ID=str(domain),
        PYTHONUNBUFFERED="1",
        RCUTILS_COLORIZED_OUTPUT="0",
        ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
        AMENT_PREFIX_PATH=os.environ.get("AMENT_PREFIX_PATH") or sys.prefix,
        RMW_IMPLEMENTATION=os.environ.get("RMW_IMPLEMENTATION") or "rmw_fastrtps_cpp",
    )
    (out / "logs").mkdir(parents=True, exist_ok=True)
    executables = {"learner": "learner_node", "actor": "actor_node", "sim": "sim_node"}
    starts: dict[str, int] = {}

    def start(name: str) -> Node:
        starts[name] = starts.get(name, 0) + 1
        return Node(name, executables[name], params, out / "logs" / f"{name}.{starts[name]}.log", env).start()

    watch = Watch(domain)
    procs = {n: start(n) for n in ("learner", "actor", "sim")}
    events, t0 = [], time.monotonic()
    deadline = t0 + a.kill_timeout
    try:
        for name, fraction in KILLS:
            at = int(a.steps * fraction)
            while watch.get("learner", "env_step") < at:
                watch.spin(0.5)
                dead = [n for n, q in procs.items() if not q.alive()]
                if dead or time.monotonic() > deadline:
                    raise RuntimeError(
                        f"before the {name} kill at step {at}: " + (f"{dead} exited" if dead else "timed out")
                    )
            before = {
                "learner_env_step": watch.get("learner", "env_step"),
                "learner_gaps": watch.get("learner", "gaps"),
                "sim_env_step": watch.get("sim", "env_step"),
            }
            procs[name].kill(signal.SIGKILL)
            procs[name].proc.wait(30)
            events.append(
                {
                    "killed": name,
                    "at_learner_step": before["learner_env_step"],
                    **before,
                    "exit_code": procs[name].proc.returncode,
                    "t_s": round(time.monotonic() - t0, 1),
                }
            )
            print(f"[soak] kill: {name} SIGKILLed at learner step {before['learner_env_step']}; restarting", flush=True)
            time.sleep(1.0)
            procs[name] = start(name)
        while any(q.alive() for q in procs.values()):
            watch.spin(1.0)
            if time.monotonic() > deadline:
                raise RuntimeError("the run did not finish within --kill-timeout")
        error = None
    except RuntimeError as e:
        error = str(e)
    finally:
        for q in procs.values():
            q.stop()
        last_status = {
            n: {
                "state": s.state,
                "env_step": s.env_step,
                "gaps": s.gaps,
                "rejected": s.rejected,
                "duplicates": s.duplicates,
            }
            for n, s in watch.status.items()
        }
        watch.close()
        lock.close()
    wall = time.monotonic() - t0
    learner_log = (out / "logs" / f"learner.{starts['learner']}.log").read_text(errors="replace")
    done = done_line(learner_log)
    m = re.search(r"resumed from \S+: (\d+) transitions", learner_log)
    resumed_at = int(m.group(1)) if m else None
    rows = results_rows(out / "results.csv")
    check = check_done(done, a.steps, first_seq=resumed_at if resumed_at is not None else -1)
    gaps_before = [e["learner_gaps"] for e in events if e["killed"] == "learner"]
    check["ok"] = check["ok"] and gaps_before == [0] and error is None
    return {
        "error": error,
        "wall_s": round(wall, 1),
        "domain": domain,
        "events": events,
        "exit_codes": {n: q.proc.returncode for n, q in procs.items()},
        "restarted_learner_resumed_at": resumed_at,
        "learner_gaps_before_its_kill": gaps_before,
        "done": done,
        "done_check": check,
        "rows_check": check_rows(rows, schedule(p)),
        "results": str(out / "results.csv"),
        "last_status": last_status,
        "log_tails": {f.stem: tail(f) for f in sorted((out / "logs").glob("*.log"))},
    }


# ---- main ------------------------------------------------------------------------------------------------
def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--steps", type=int, default=200_000)
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks/results/soak")
    ap.add_argument("--phases", default=",".join(PHASES))
    ap.add_argument("--task", default="Hopper-v5")
    ap.add_argument("--demos", default="bags/hopper")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument(
        "--hidden",
        type=lambda s: [int(x) for x in s.split(",")],
        default=[32, 32],
        help="policy, critic, discriminator and RND layers, e.g. 32,32",
    )
    ap.add_argument("--batch-size", type=int, default=64)
    ap.add_argument("--eval-interval", type=int, default=10_000)
    ap.add_argument("--eval-episodes", type=int, default=5)
    ap.add_argument("--run-id", default="soak")
    ap.add_argument("--kill-timeout", type=float, default=4 * 3600.0, help="seconds the kill phase may take")
    ap.add_argument("--set", nargs="*", default=[], metavar="FIELD=VALUE", help="further parameters, all phases")
    ap.add_argument("--fresh", action="store_true", help="delete the phases' folders first")
    ap.add_argument(
        "--collect",
        action="store_true",
        help="dds: read the result of a launch that ran to its end from its files (launch.log, the "
        "node logs, results.csv) instead of launching; for a runner stopped while it ran",
    )
    a = ap.parse_args(argv)
    phases = [x for x in a.phases.split(",") if x]
    if bad := [x for x in phases if x not in PHASES]:
        ap.error(f"--phases: unknown {bad}; known {list(PHASES)}")
    if a.collect and phases != ["dds"]:
        ap.error("--collect reads the dds phase only: --phases dds")
    p = settings(a)
    a.out.mkdir(parents=True, exist_ok=True)
    summary_path = a.out / "summary.json"
    summary = json.loads(summary_path.read_text()) if summary_path.exists() else {}
    summary.update({"steps": a.steps, "settings": p, "machine": machine(), "phases": summary.get("phases", {})})
    runners = {"dds": phase_dds, "inproc": phase_inproc, "kill": phase_kill}
    for name in phases:
        out = a.out / name
        if a.fresh and out.exists():
            shutil.rmtree(out)
        marker = out / "phase.json"
        if marker.exists():
            print(f"[soak] {name}: done before ({marker}); skipped", flush=True)
            summary["phases"][name] = json.loads(marker.read_text())
            continue
        out.mkdir(parents=True, exist_ok=True)
        print(f"[soak] {name}: {a.steps} steps, output {out}", flush=True)
        result = {
            "started": time.strftime("%Y-%m-%d %H:%M:%S"),
            "steps": a.steps,
            **runners[name](a, p, out),
            "commit": machine()["commit"],
        }
        summary["phases"][name] = result
        summary_path.write_text(json.dumps(summary, indent=1))
        if result.get("exit_code", 0) == 0 and not result.get("error"):
            marker.write_text(json.dumps(result, indent=1))
        print(f"[soak] {name}: {result['wall_s']} s, exit {result.get('exit_code', result.get('error'))}", flush=True)
    ph = summary["phases"]
    if "dds" in ph and "inproc" in ph:
        summary["dds_equals_inproc"] = compare_rows(
            results_rows(Path(ph["dds"]["results"])), results_rows(Path(ph["inproc"]["results"]))
        )
    checks = {}
    for name, r in ph.items():
        checks[name] = (
            r["rows_check"]["ok"]
            and r.get("done_check", {"ok": True})["ok"]
            and r.get("exit_code", 0) == 0
            and not r.get("error")
        )
    if "dds_equals_inproc" in summary:
        checks["dds_equals_inproc"] = summary["dds_equals_inproc"]["ok"]
    summary["checks"] = checks
    summary_path.write_text(json.dumps(summary, indent=1))
    for name, r in ph.items():
        done = r.get("done") or {}
        print(
            f"[soak] {name}: {r['wall_s']} s, rows {r['rows_check']['steps']}, "
            + (f"done: {done.get('line', 'none')}" if "done" in r else ""),
            flush=True,
        )
    print(json.dumps({"checks": checks, "summary": str(summary_path)}), flush=True)
    return 0 if checks and all(checks.values()) else 1


if __name__ == "__main__":
    sys.exit(main())
