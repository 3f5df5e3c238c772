"""Learning-curve PNGs from evaluation CSVs, like the paper's Fig. 1: per task one panel, per algorithm the
mean over seeds of the evaluation return (solid) and +- one sample standard deviation (ddof = 1) among seeds
(shaded), with an optional dashed line at the demonstrations' quality (Table 1, dac_ros.config TASKS). A curve
averages only the seeds that reach its last step, at the steps every one of them has (`aggregate`): a seed still
behind is left out and counted in the legend, never averaged into part of the curve.

    python -m dac_ros.experiments.plots results/*.csv -o out.png [--no-demo-line] [--dpi 100] [--cols 3]
        [--label dacreg="DAC, policy_reg=1e-3"]     # rows of files matching 'dacreg' as their own curve

CSV columns (dac_ros.run.evaluation.CSV_FIELDS): task, algorithm, seed, env_step, policy_version, mean_return,
std_return, returns, commit; only task, algorithm, seed, env_step and mean_return are needed here. A row
repeated for the same (task, algorithm, seed, env_step), as a resumed run may write, counts once (the last).
"""

from __future__ import annotations

import argparse
import csv
import math
import os
import sys
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dac_ros.experiments.methods import COLORS, LABELS  # one record per method: dac_ros/experiments/methods.py
from dac_ros.tasks import TASKS

REQUIRED = ("task", "algorithm", "seed", "env_step", "mean_return")

_TASK_ORDER = tuple(TASKS)  # the paper's order (tasks.TASKS)


class PlotError(ValueError):
    """An evaluation CSV that cannot be plotted (missing, empty, lacking columns, bad values)."""


@dataclass(frozen=True)
class Point:
    task: str
    algorithm: str
    seed: int
    env_step: int
    mean_return: float


@dataclass
class Curve:
    """One algorithm on one task: per env_step the mean and sample std (ddof = 1; NaN for one seed) over `seeds`,
    the seeds that reach the furthest step, at the steps each of them has; `behind`: the seeds left out (their
    last evaluation is before the furthest step)."""

    task: str
    algorithm: str
    steps: np.ndarray
    mean: np.ndarray
    std: np.ndarray
    n_seeds: np.ndarray
    seeds: tuple[int, ...]
    behind: tuple[int, ...] = ()


def read_points(path: str | os.PathLike) -> list[Point]:
    """The rows of one evaluation CSV; PlotError naming the file and line for anything unusable."""
    path = Path(path)
    if not path.is_file():
        raise PlotError(f"{path}: no such evaluation CSV")
    with path.open(newline="") as f:
        reader = csv.DictReader(f)
        if not reader.fieldnames:
            raise PlotError(f"{path}: empty file (expected a header with {', '.join(REQUIRED)})")
        missing = [c for c in REQUIRED if c not in reader.fieldnames]
        if missing:
            raise PlotError(f"{path}: missing column(s) {', '.join(missing)}; header is {', '.join(reader.fieldnames)}")
        points = []
        for line, row in enumerate(reader, start=2):
            try:
                points.append(
                    Point(
                        row["task"], row["algorithm"], int(row["seed"]), int(row["env_step"]), float(row["mean_return"])
                    )
                )
            except (TypeError, ValueError) as e:
                raise PlotError(f"{path}: line {line}: {e} in {dict(row)}") from None
            if not points[-1].task or not points[-1].algorithm:
                raise PlotError(f"{path}: line {line}: empty task or algorithm")
    if not points:
        raise PlotError(f"{path}: no evaluation rows")
    return points


def aggregate(points: Iterable[Point]) -> list[Curve]:
    """Per (task, algorithm): the mean and the sample standard deviation (ddof = 1) over the seeds that reach the
    furthest step any seed has (a finite return there), at the steps where every one of them has a finite return;
    the other seeds are `behind` (so each point of a curve averages the same seeds)."""
    runs: dict[tuple[str, str], dict[int, dict[int, float]]] = {}
    for p in points:
        runs.setdefault((p.task, p.algorithm), {}).setdefault(p.seed, {})[p.env_step] = p.mean_return
    curves = []
    for (task, algo), by_seed in runs.items():
        finite = {seed: {s: v for s, v in c.items() if math.isfinite(v)} for seed, c in by_seed.items()}
        last = max((max(c) for c in finite.values() if c), default=None)
        kept = sorted(seed for seed, c in finite.items() if c and max(c) == last)
        behind = tuple(sorted(set(by_seed) - set(kept)))
        steps = np.array(sorted(set.intersection(*(set(finite[k]) for k in kept))) if kept else [], dtype=np.int64)
        vals = np.array([[finite[k][s] for s in steps] for k in kept], dtype=float).reshape(len(kept), len(steps))
        mean = vals.mean(axis=0) if kept else np.full(len(steps), np.nan)
        std = vals.std(axis=0, ddof=1) if len(kept) > 1 else np.full(len(steps), np.nan)
        curves.append(Curve(task, algo, steps, mean, std, np.full(len(steps), len(kept)), tuple(kept), behind))
    return curves


def _task_key(task: str) -> tuple[int, str]:
    return (_TASK_ORDER.index(task) if task in _TASK_ORDER else len(_TASK_ORDER), task)


def _algo_key(algo: str) -> tuple[int, str]:
    order = list(COLORS)
    return (order.index(algo) if algo in order else len(order), algo)


def demo_quality(task: str) -> float | None:
    """Table 1's demonstration return for `task` (None for tasks without one)."""
    from dac_ros.tasks import TASKS, TEST_TASKS

    spec = TASKS.get(task) or TEST_TASKS.get(task)
    return spec.demo_quality if spec is not None else None


def seed_count(c: Curve) -> str:
    """'n=3 seeds', with '+1 behind, not drawn' where seeds stop before the curve's last step."""
    n = len(c.seeds)
    text = f"n={n} seed{'s' if n != 1 else ''}"
    return text + (f", +{len(c.behind)} behind, not drawn" if c.behind else "")


BAND_CAPTION = (
    "line: mean over the n seeds in the legend (those that reach the curve's last step); band: ± 1 "
    "sample std (ddof = 1) over them (none for n = 1)"
)
"""What a learning curve's line and band are, written on every figure of `plot_learning_curves`."""


def relabel(points: list[Point], path: str | os.PathLike, labels: dict[str, str]) -> list[Point]:
    """Rows of a CSV whose path contains a key of `labels` are drawn as that label's curve (a variant of
    an algorithm, e.g. DAC with a config override, apart from the default)."""
    for pattern, name in labels.items():
        if pattern in str(path):
            return [Point(p.task, name, p.seed, p.env_step, p.mean_return) for p in points]
    return points


def load_curves(paths: Sequence[str | os.PathLike], labels: dict[str, str] | None = None) -> list[Curve]:
    """The curves of the CSVs at `paths`, variants relabelled (see `relabel`)."""
    if not paths:
        raise PlotError("no evaluation CSV given")
    return aggregate(p for path in paths for p in relabel(read_points(path), path, labels or {}))


def plot_learning_curves(
    paths: Sequence[str | os.PathLike],
    out: str | os.PathLike,
    *,
    demo_line: bool = True,
    dpi: int = 100,
    panel_size: tuple[float, float] = (4.5, 3.5),
    cols: int | None = None,
    title: str | None = None,
    labels: dict[str, str] | None = None,
    curves: list[Curve] | None = None,
    demo_values: dict[str, tuple[float | None, str]] | None = None,
) -> Path:
    """Read the CSVs (or take `curves` already read), draw one panel per task and write a PNG of
    (cols * panel_w * dpi) x (rows * panel_h * dpi) pixels to `out` (a panel's size holds its legend, under the
    axes, outside the data). Returns the path. `demo_values`: per task the dashed line's (return, legend label)
    in place of Table 1's (e.g. a bag's measured mean). The figure's title says what line and band are
    (BAND_CAPTION)."""
    curves = curves if curves is not None else load_curves(paths, labels)
    tasks = sorted({c.task for c in curves}, key=_task_key)
    ncols = cols or min(len(tasks), 3)
    nrows = math.ceil(len(tasks) / ncols)

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(
        nrows,
        ncols,
        figsize=(panel_size[0] * ncols, panel_size[1] * nrows),
        dpi=dpi,
        squeeze=False,
        layout="constrained",
    )
    for ax in axes.flat[len(tasks) :]:
        ax.set_visible(False)
    palette = iter(plt.rcParams["axes.prop_cycle"].by_key()["color"][6:] * 10)
    colors = {a: COLORS.get(a) or next(palette) for a in sorted({c.algorithm for c in curves}, key=_algo_key)}
    for ax, task in zip(axes.flat, tasks):
        for c in sorted((c for c in curves if c.task == task), key=lambda c: _algo_key(c.algorithm)):
            color = colors[c.algorithm]
            label = f"{LABELS.get(c.algorithm, c.algorithm)} ({seed_count(c)})"
            ax.plot(
                c.steps, c.mean, color=color, lw=1.6, label=label, marker="o" if len(c.steps) < 3 else None, ms=4
            )  # a lone point is visible too
            if len(c.seeds) > 1:
                ax.fill_between(c.steps, c.mean - c.std, c.mean + c.std, color=color, alpha=0.2, lw=0)
        quality, demo_label = (demo_values or {}).get(task) or (demo_quality(task), "demonstrations (Table 1)")
        if demo_line and quality is not None:
            ax.axhline(quality, color="0.35", ls="--", lw=1.0, label=demo_label)
        ax.set_title(task)
        ax.set_xlabel("environment steps")
        ax.set_ylabel("evaluation return")
        ax.grid(alpha=0.3)
        ax.ticklabel_format(axis="x", style="sci", scilimits=(0, 3))
        labels_here = ax.get_legend_handles_labels()[1]
        ncol = 1 if max((len(t) for t in labels_here), default=0) > 0.55 * 10 * panel_size[0] else 2
        ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.2), ncol=ncol, frameon=False)
    import textwrap

    caption = "\n".join(textwrap.wrap(BAND_CAPTION, width=max(40, int(13 * panel_size[0] * ncols))))
    fig.suptitle((f"{title}\n" if title else "") + caption, fontsize=9)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=dpi)
    plt.close(fig)
    return out


def summary_table(
    paths: Sequence[str | os.PathLike], labels: dict[str, str] | None = None, curves: list[Curve] | None = None
) -> str:
    """A markdown table: per task and env_step, each algorithm's mean +- std over seeds (n seeds)."""
    curves = curves if curves is not None else load_curves(paths, labels)
    lines = []
    for task in sorted({c.task for c in curves}, key=_task_key):
        cs = sorted((c for c in curves if c.task == task), key=lambda c: _algo_key(c.algorithm))
        steps = sorted({int(s) for c in cs for s in c.steps})
        lines += [
            f"| {task} | " + " | ".join(LABELS.get(c.algorithm, c.algorithm) for c in cs) + " |",
            "|---|" + "---|" * len(cs),
        ]
        for step in steps:
            cells = []
            for c in cs:
                hit = np.flatnonzero(c.steps == step)
                cells.append(f"{c.mean[hit[0]]:.1f} +- {c.std[hit[0]]:.1f} (n={c.n_seeds[hit[0]]})" if len(hit) else "")
            lines.append(f"| {step} | " + " | ".join(cells) + " |")
        lines.append("")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m dac_ros.experiments.plots", description=__doc__.split("\n\n")[0])
    p.add_argument("csv", nargs="+", help="evaluation CSVs (dac_ros.run.evaluation format)")
    p.add_argument("-o", "--output", default="learning_curves.png")
    p.add_argument("--no-demo-line", action="store_true", help="no dashed line at Table 1's demonstration quality")
    p.add_argument("--dpi", type=int, default=100)
    p.add_argument("--cols", type=int, default=0, help="panels per row (default: up to 3)")
    p.add_argument("--title", default="")
    p.add_argument("--table", action="store_true", help="also print mean +- std over seeds per step (markdown)")
    p.add_argument(
        "--label",
        action="append",
        default=[],
        metavar="PATTERN=NAME",
        help="draw the rows of CSVs whose path contains PATTERN as the curve NAME (repeatable)",
    )
    a = p.parse_args(argv)
    labels = {}
    for item in a.label:
        pattern, sep, name = item.partition("=")
        if not sep or not pattern or not name:
            print(f"dac_ros.experiments.plots: --label {item!r}: expected PATTERN=NAME", file=sys.stderr)
            return 2
        labels[pattern] = name
    try:
        curves = load_curves(a.csv, labels)
        out = plot_learning_curves(
            a.csv,
            a.output,
            demo_line=not a.no_demo_line,
            dpi=a.dpi,
            cols=a.cols or None,
            title=a.title or None,
            curves=curves,
        )
        if a.table:
            print(summary_table(a.csv, curves=curves))
    except PlotError as e:
        print(f"dac_ros.experiments.plots: {e}", file=sys.stderr)
        return 2
    print(out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
