#!/usr/bin/env python
"""Are two sets of learning curves the same curve within seed noise? Two groups of evaluation CSVs (one per
seed, the dac_ros.run.evaluation format), for example DAC in float32 and in bf16 (issue 14, item 3):

- per evaluation step both groups reached: the mean over seeds, the standard deviation among seeds, the
  difference of the means and its standard error sqrt(s_a^2 / n_a + s_b^2 / n_b);
- per seed, the mean return over training (the area under the piecewise-linear curve from the first to the
  last common step, over that width), and the same comparison of the two groups' means of it.

Criterion (an interpretation of "within seed noise"): every per-step difference and the difference of the
mean returns over training within 2 standard errors. With 3 seeds a group this is a loose test: it can
only say the difference is not larger than the seeds' own spread, not that there is none.

    .venv/bin/python benchmarks/diagnostics/compare_curves.py --a 'results/x/dac_fp32_s*.csv' \
        --b 'results/x/dac_bf16_s*.csv' [--names fp32,bf16]
Last line: one JSON object.
"""

from __future__ import annotations

import argparse
import csv
import glob
import json
import math
import statistics


def curves(pattern: str) -> dict[str, dict[int, float]]:
    """{csv path: {env_step: mean_return}} of the CSVs matching `pattern`."""
    out = {}
    for path in sorted(glob.glob(pattern)):
        with open(path, newline="") as f:
            out[path] = {int(r["env_step"]): float(r["mean_return"]) for r in csv.DictReader(f)}
    if not out:
        raise SystemExit(f"compare_curves: no CSV matches {pattern!r}")
    return out


def mean_over_training(curve: dict[int, float], steps: list[int]) -> float:
    """Area under the piecewise-linear curve through `steps` over their width (the mean return)."""
    area = sum((curve[a] + curve[b]) / 2 * (b - a) for a, b in zip(steps, steps[1:]))
    return area / (steps[-1] - steps[0])


def summary(values: list[float]) -> tuple[float, float]:
    return statistics.fmean(values), statistics.stdev(values) if len(values) > 1 else 0.0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--a", required=True, help="glob of the first group's CSVs")
    p.add_argument("--b", required=True, help="glob of the second group's CSVs")
    p.add_argument("--names", default="a,b")
    args = p.parse_args(argv)
    name_a, name_b = args.names.split(",")
    ca, cb = curves(args.a), curves(args.b)
    steps = sorted(set.intersection(*(set(c) for c in [*ca.values(), *cb.values()])))
    if len(steps) < 2:
        raise SystemExit(f"compare_curves: fewer than 2 evaluation steps common to every CSV ({steps})")
    print(f"{name_a}: {len(ca)} seeds ({', '.join(ca)}); {name_b}: {len(cb)} seeds ({', '.join(cb)})")
    print(f"| step | {name_a} | {name_b} | difference | 2 SE | within |")
    print("|---|---|---|---|---|---|")
    rows, within_all = [], True
    for s in steps:
        (ma, sa), (mb, sb) = summary([c[s] for c in ca.values()]), summary([c[s] for c in cb.values()])
        se = math.sqrt(sa**2 / len(ca) + sb**2 / len(cb))
        ok = abs(mb - ma) <= 2 * se
        within_all &= ok
        rows.append(
            {
                "step": s,
                name_a: [round(ma, 1), round(sa, 1)],
                name_b: [round(mb, 1), round(sb, 1)],
                "difference": round(mb - ma, 1),
                "two_se": round(2 * se, 1),
                "within": ok,
            }
        )
        print(
            f"| {s} | {ma:.0f} ± {sa:.0f} | {mb:.0f} ± {sb:.0f} | {mb - ma:+.0f} | {2 * se:.0f} | "
            f"{'yes' if ok else 'no'} |"
        )
    auc_a = [mean_over_training(c, steps) for c in ca.values()]
    auc_b = [mean_over_training(c, steps) for c in cb.values()]
    (ma, sa), (mb, sb) = summary(auc_a), summary(auc_b)
    se = math.sqrt(sa**2 / len(ca) + sb**2 / len(cb))
    auc_ok = abs(mb - ma) <= 2 * se
    print(
        f"mean return over training ({steps[0]}-{steps[-1]}): {name_a} {ma:.0f} ± {sa:.0f}, {name_b} {mb:.0f} ± "
        f"{sb:.0f}, difference {mb - ma:+.0f}, 2 SE {2 * se:.0f}: {'within' if auc_ok else 'outside'}"
    )
    same = within_all and auc_ok
    print(
        f"verdict: {'the same curve within seed noise' if same else 'different beyond seed noise'} "
        f"(every step within 2 SE: {within_all}; mean over training within 2 SE: {auc_ok})"
    )
    print(
        json.dumps(
            {
                "names": [name_a, name_b],
                "seeds": [len(ca), len(cb)],
                "steps": rows,
                "mean_over_training": {
                    name_a: [round(x, 1) for x in auc_a],
                    name_b: [round(x, 1) for x in auc_b],
                    "difference": round(mb - ma, 1),
                    "two_se": round(2 * se, 1),
                    "within": auc_ok,
                },
                "same_within_noise": same,
            }
        )
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
