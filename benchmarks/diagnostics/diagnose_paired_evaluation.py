#!/usr/bin/env python
"""One learner evaluated two ways: two study methods whose training is the same run seed for seed (a switch that
changes only what is evaluated, e.g. `dac_plus` against `dac_plus_evalavg1k`, config.DACConfig.eval_policy_tau).

First it checks that claim on the study's files: per seed, the learner statistics of both methods
(`<out>/<task>/train/<method>_s<seed>.csv`) must be equal, statistic for statistic, at every step both reached (and
the rows' policy versions too); a difference ends the script with its place, since the comparison below would then
mix training noise into it. Then, per evaluation step both reached and per seed, the paired difference b - a of
the evaluation returns, and per method:
- the mean return over the common steps (every seed and step one pair);
- churn: the mean |return(t) - return(t - 10k)| over consecutive evaluations from --from-step on, per seed;
- falls: evaluations from --from-step on below --fall x the seed's best return under a (a policy that falls
  where the same learner scored well).

    .venv/bin/python benchmarks/diagnostics/diagnose_paired_evaluation.py --task Hopper-v5 --a dac_plus \
        --b dac_plus_evalavg1k --seeds 0-2 [--out benchmarks/results/study] [--from-step 30000] [--fall 0.6]
Last line: one JSON object.
"""

from __future__ import annotations

import argparse
import csv
import json
import statistics
import sys
from pathlib import Path

NAME = "diagnose_paired_evaluation"


def seeds_of(text: str) -> list[int]:
    out: list[int] = []
    for part in text.split(","):
        lo, _, hi = part.partition("-")
        out += list(range(int(lo), int(hi or lo) + 1))
    return out


def rows(path: Path) -> list[dict[str, str]]:
    if not path.exists():
        raise SystemExit(f"{NAME}: {path} does not exist")
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def check_same_learner(out: Path, task: str, a: str, b: str, seed: int) -> int:
    """The number of learner statistics compared; SystemExit naming the first difference."""
    ta = {(r["env_step"], r["stat"]): r["mean"] for r in rows(out / task / "train" / f"{a}_s{seed}.csv")}
    tb = {(r["env_step"], r["stat"]): r["mean"] for r in rows(out / task / "train" / f"{b}_s{seed}.csv")}
    common = sorted(set(ta) & set(tb), key=lambda k: (int(k[0]), k[1]))
    for k in common:
        if ta[k] != tb[k]:
            raise SystemExit(
                f"{NAME}: seed {seed}: {k[1]} at step {k[0]} is {ta[k]} under {a} and {tb[k]} under {b}: "
                "not the same learner"
            )
    return len(common)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--task", required=True)
    p.add_argument("--a", required=True, help="the method evaluated the plain way")
    p.add_argument("--b", required=True, help="the method evaluated the other way")
    p.add_argument("--seeds", default="0-2")
    p.add_argument("--out", default="benchmarks/results/study")
    p.add_argument("--from-step", type=int, default=30_000)
    p.add_argument("--fall", type=float, default=0.6)
    args = p.parse_args(argv)
    out, seeds = Path(args.out), seeds_of(args.seeds)
    curves: dict[str, dict[int, dict[int, float]]] = {args.a: {}, args.b: {}}
    checked = 0
    for s in seeds:
        checked += check_same_learner(out, args.task, args.a, args.b, s)
        for m in (args.a, args.b):
            curves[m][s] = {
                int(r["env_step"]): float(r["mean_return"]) for r in rows(out / args.task / f"{m}_s{s}.csv")
            }
        va = {int(r["env_step"]): r["policy_version"] for r in rows(out / args.task / f"{args.a}_s{s}.csv")}
        vb = {int(r["env_step"]): r["policy_version"] for r in rows(out / args.task / f"{args.b}_s{s}.csv")}
        if any(va[k] != vb[k] for k in set(va) & set(vb)):
            raise SystemExit(f"{NAME}: seed {s}: the rows' policy versions differ: not the same learner")
    steps = sorted(set.intersection(*(set(c) for m in curves for c in curves[m].values())))
    if not steps:
        raise SystemExit(f"{NAME}: no evaluation step that every seed of both methods reached")
    print(f"{args.task}: {args.a} (a) against {args.b} (b), seeds {seeds}; {checked} learner statistics equal")
    print(f"{'step':>8} {'a mean':>9} {'b mean':>9} {'b - a':>9}  per seed b - a")
    for t in steps:
        da = [curves[args.a][s][t] for s in seeds]
        db = [curves[args.b][s][t] for s in seeds]
        diffs = " ".join(f"{y - x:+8.0f}" for x, y in zip(da, db))
        ma, mb = statistics.mean(da), statistics.mean(db)
        print(f"{t:>8} {ma:9.0f} {mb:9.0f} {mb - ma:+9.0f}  {diffs}")
    late = [t for t in steps if t >= args.from_step]
    summary: dict[str, dict[str, float]] = {}
    for m in (args.a, args.b):
        c = curves[m]
        churn = [
            statistics.mean(abs(c[s][t] - c[s][u]) for u, t in zip(late, late[1:])) for s in seeds if len(late) > 1
        ]
        best = {s: max(curves[args.a][s][t] for t in steps) for s in seeds}
        falls = sum(c[s][t] < args.fall * best[s] for s in seeds for t in late)
        summary[m] = {
            "mean_return": statistics.mean(c[s][t] for s in seeds for t in steps),
            "churn": statistics.mean(churn) if churn else float("nan"),
            "falls": falls,
            "evaluations_from_step": len(late) * len(seeds),
        }
        print(
            f"{m}: mean return {summary[m]['mean_return']:.0f} over {len(steps)} steps x {len(seeds)} seeds; churn "
            f"{summary[m]['churn']:.0f} from {args.from_step} on; {falls} of {len(late) * len(seeds)} evaluations "
            f"below {args.fall} x the seed's best under {args.a}"
        )
    print(json.dumps({"task": args.task, "a": args.a, "b": args.b, "seeds": seeds, "steps": steps, **summary}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
