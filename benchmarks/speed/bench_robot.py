"""The robot path learning InvertedPendulum-v5 or Hopper-v5 (docs/robot.md, "Measured"): the stand-in robot at
50 Hz, the bridge, the actor and a learner (SAC unless --algorithm), through `dac-launch robot:=`, free-running.
Prints the evaluation rows (deterministic episodes run on the stand-in robot by the bridge, true return) and the
bridge's statistics line (transitions, stale, late, dropped, resets, answer latency).

    source scripts/env.sh && python benchmarks/speed/bench_robot.py [--task hopper] [--steps 8000]
        [--algorithm dac --demos bags/hopper] [--out runs/bench_robot]
"""

from __future__ import annotations

import argparse
import csv
import re
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
CONFIGS = {
    "inverted_pendulum": ROOT / "dac_ros" / "robot" / "configs" / "standin_inverted_pendulum.yaml",
    "hopper": ROOT / "dac_ros" / "robot" / "configs" / "standin_hopper.yaml",
}


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--task", choices=sorted(CONFIGS), default="inverted_pendulum", help="the stand-in robot's task")
    p.add_argument("--algorithm", default="sac")
    p.add_argument("--demos", default="", help="demonstration bag (dac, ddpgfd, ...)")
    p.add_argument("--steps", type=int, default=8000)
    p.add_argument("--warmup", type=int, default=1000)
    p.add_argument("--eval-interval", type=int, default=4000)
    p.add_argument("--eval-episodes", type=int, default=2)
    p.add_argument("--out", default=f"runs/bench_robot_{time.strftime('%Y%m%d-%H%M%S')}")
    a = p.parse_args()
    args = [
        f"robot:={CONFIGS[a.task]}",
        f"algorithm:={a.algorithm}",
        *([f"demos:={a.demos}"] if a.demos else []),
        f"total_steps:={a.steps}",
        f"warmup_steps:={a.warmup}",
        f"eval_interval:={a.eval_interval}",
        f"eval_episodes:={a.eval_episodes}",
        "hidden:=[64,64]",
        "compile:=false",
        "rerun:=none",
        "progress:=30",
        f"output:={a.out}",
    ]
    t = time.monotonic()
    proc = subprocess.run([str(Path(sys.executable).parent / "dac-launch"), *args], capture_output=True, text=True)
    seconds = time.monotonic() - t
    out = proc.stdout + proc.stderr
    (Path(a.out) / "bench.log").write_text(out)
    print(f"dac-launch exit code {proc.returncode} in {seconds:.0f} s ({a.steps} steps)")
    for line in out.splitlines():
        if re.search(r"bridge done:|\[learner\].*(done:|collected)", line):
            print(line)
    results = Path(a.out) / "results.csv"
    if results.exists():
        for row in csv.DictReader(results.open()):
            print(
                f"evaluation at step {row['env_step']}: return {float(row['mean_return']):.1f} "
                f"+- {float(row['std_return']):.1f}"
            )
    return proc.returncode


if __name__ == "__main__":
    sys.exit(main())
