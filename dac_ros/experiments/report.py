"""The study's report (dac-study plot / summary, experiments/study.py): the CSVs of a study read back, the figures
(Fig. 1, Fig. 2, the variants, the learner's diagnostics, the performance profiles) and the summary tables."""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from dac_ros.experiments.methods import (  # one record per method
    ABLATIONS,
    FIG1_METHODS,
    METHODS,
    MODERN,
    VARIANTS,
)
from dac_ros.experiments.plan import BEGIN, DEMO_BAGS, END, PAPER_TASKS, ROOT, SUMMARY_STEPS

# ---- results: the CSVs of a study ------------------------------------------------------------------------


def study_points(out: Path):
    """The evaluation rows of <out>/<task>/<method>_s<seed>.csv, each labelled with the file's method
    (the ablations' rows say algorithm dac); PlotError naming a file whose rows disagree with its name."""
    from dac_ros.experiments.plots import PlotError, Point, read_points

    points = []
    files = sorted(out.glob("*/*_s*.csv"))
    if not files:
        raise PlotError(f"{out}: no <task>/<method>_s<seed>.csv files")
    for path in files:
        m = re.fullmatch(r"(.+)_s(\d+)\.csv", path.name)
        if not m:
            continue
        method, seed, task = m.group(1), int(m.group(2)), path.parent.name
        for p in read_points(path):
            if p.task != task or p.seed != seed or p.algorithm != METHODS.get(method, (p.algorithm,))[0]:
                raise PlotError(
                    f"{path}: row of {p.task} {p.algorithm} seed {p.seed} in the file of {task} {method} seed {seed}"
                )
            points.append(Point(task, method, seed, p.env_step, p.mean_return))
    return points


def demo_return(task: str) -> tuple[float | None, str]:
    """The demonstrations' mean return of `task`: the shipped bag's recorded mean, else Table 1's."""
    import yaml

    bag = DEMO_BAGS.get(task)
    if bag and (ROOT / bag / "metadata.yaml").is_file():
        meta = yaml.safe_load((ROOT / bag / "metadata.yaml").read_text()) or {}
        value = (meta.get("rosbag2_bagfile_information", {}).get("custom_data") or {}).get("mean_return")
        if value is not None:
            return float(value), "bag"
    from dac_ros.experiments.plots import demo_quality

    q = demo_quality(task)
    return q, "Table 1" if q is not None else "-"


def plot_study(out: Path, dpi: int = 100) -> list[Path]:
    """fig1.png (the Fig. 1 methods, one panel per task), fig2.png (HalfCheetah-v5: DAC and its ablations) and
    variants.png (per task with a variant: each variant beside the method it changes), each with the
    demonstrations' mean return (the bag's) dashed; diagnostics.png (the learner's statistics,
    `plot_diagnostics`) when the trials wrote them."""
    from dac_ros.experiments.plots import aggregate, plot_learning_curves

    curves = aggregate(study_points(out))
    demo_lines = {c.task: (demo_return(c.task)[0], "demonstrations (bag mean)") for c in curves}
    written = []
    fig1 = [c for c in curves if c.algorithm not in ABLATIONS and c.algorithm not in VARIANTS]
    if fig1:
        written.append(
            plot_learning_curves(
                [],
                out / "fig1.png",
                curves=fig1,
                dpi=dpi,
                demo_values=demo_lines,
                panel_size=(4.8, 5.0),
                title="Delayed reward, N = 10",
            )
        )
    fig2 = [c for c in curves if c.task == "HalfCheetah-v5" and c.algorithm in ("dac", *ABLATIONS)]
    if any(c.algorithm in ABLATIONS for c in fig2):
        written.append(
            plot_learning_curves(
                [],
                out / "fig2.png",
                curves=fig2,
                dpi=dpi,
                demo_values=demo_lines,
                panel_size=(6.0, 5.0),
                title="DAC without one KL term, N = 10",
            )
        )
    variants = [(c.task, c.algorithm) for c in curves if c.algorithm in VARIANTS]
    bases = {(task, METHODS[v][0]) for task, v in variants}
    shown = [c for c in curves if (c.task, c.algorithm) in {*variants, *bases}]
    if variants:
        written.append(
            plot_learning_curves(
                [],
                out / "variants.png",
                curves=shown,
                dpi=dpi,
                demo_values=demo_lines,
                panel_size=(6.0, 6.0),
                title="Labelled variants beside the method each changes",
            )
        )
    diagnostics = plot_diagnostics(out, dpi)
    if diagnostics is not None:
        written.append(diagnostics)
    profiles = plot_profiles(out, dpi=dpi)
    if profiles is not None:
        written.append(profiles)
    return written


def plot_profiles(out: Path, step: int | None = None, dpi: int = 100) -> Path | None:
    """profiles.png: rliable's performance profiles of the normalised scores at `step` (None: the furthest step up
    to 200k at which a method has seeds on all five paper tasks), over the five tasks and per task, for the methods
    with seeds on all five (dac_ros.experiments.stats.write_profiles); None if no method has."""
    from dac_ros.experiments.plots import _algo_key
    from dac_ros.experiments.stats import aggregate_matrices, scores_at, write_profiles

    cells = study_cells(out)
    tasks = [t for t in PAPER_TASKS if any(k[0] == t for k in cells)]
    methods = sorted({m for _, m in cells}, key=_algo_key)
    runs = {k: c.runs for k, c in cells.items()}
    demos = {t: demo_return(t)[0] for t in tasks}
    if step is None:
        steps = sorted({s for c in cells.values() for r in c.runs.values() for s in r if s <= 200_000}, reverse=True)
        step = next((s for s in steps if aggregate_matrices(scores_at(runs, demos, s), PAPER_TASKS, methods)), None)
        if step is None:
            return None
    return write_profiles(runs, demos, tasks, methods, step, PAPER_TASKS, out / "profiles.png", dpi=dpi)


DIAGNOSTICS = (
    ("support/replay", "support estimate on replay states (Eq. 15)"),
    ("kl_reward", "augmented reward (Eq. 9, clipped)"),
    ("log_ratio", "log D/(1-D) ~ log pi/pi_E"),
    ("policy/log_std", "policy log std (mean)"),
    ("entropy", "policy entropy estimate (SAC)"),
    ("q_mean", "mean Q on replay"),
)
"""The learner statistics of diagnostics.png (dac_ros/run/train_stats.py names), each with its panel's label."""


def train_stats_curves(out: Path) -> dict[tuple[str, str, str], tuple[np.ndarray, np.ndarray, np.ndarray, int]]:
    """{(task, method, stat): (steps, mean over seeds, sample std over seeds (ddof = 1; NaN for one seed), seeds)}
    from <out>/<task>/train/*.csv: over the seeds that reach the cell's furthest step of the statistic (a seed still
    behind is left out, not allowed to cut the curve short), at the steps each of them has; PlotError naming a
    file that does not parse."""
    from dac_ros.experiments.plots import PlotError
    from dac_ros.experiments.stats import sample_std
    from dac_ros.run.train_stats import read_train_stats

    per_seed: dict[tuple[str, str, str], list[tuple[np.ndarray, np.ndarray]]] = {}
    for path in sorted(out.glob("*/train/*_s*.csv")):
        m = re.fullmatch(r"(.+)_s(\d+)\.csv", path.name)
        if not m:
            continue
        task = path.parent.parent.name
        try:
            stats = read_train_stats(path)
        except (OSError, ValueError) as e:
            raise PlotError(str(e)) from None
        for stat, (steps, means) in stats.items():
            per_seed.setdefault((task, m.group(1), stat), []).append((steps, means))
    curves = {}
    for key, runs in per_seed.items():
        last = max((int(s.max()) for s, _ in runs if len(s)), default=None)
        runs = [(s, v) for s, v in runs if len(s) and int(s.max()) == last]
        if not runs:
            continue
        common = sorted(set.intersection(*(set(s.tolist()) for s, _ in runs)))
        if not common:
            continue
        vals = np.array([[dict(zip(s.tolist(), v.tolist()))[t] for t in common] for s, v in runs])
        curves[key] = (np.array(common), vals.mean(0), sample_std(vals, axis=0), len(runs))
    return curves


def plot_diagnostics(out: Path, dpi: int = 100) -> Path | None:
    """diagnostics.png: per task (columns) the learner statistics of DIAGNOSTICS (rows) over training, for every
    method that reports them: the mean over the seeds that reach the furthest logged step (`train_stats_curves`)
    with a band of one sample standard deviation (ddof = 1) among them; one legend per task under its column, with
    each method's seeds; None without train/ data."""
    from dac_ros.experiments.plots import COLORS, LABELS, _algo_key, _task_key

    curves = train_stats_curves(out)
    stats = [(k, label) for k, label in DIAGNOSTICS if any(key[2] == k for key in curves)]
    if not stats:
        return None
    tasks = sorted({key[0] for key in curves}, key=_task_key)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(
        len(stats),
        len(tasks),
        figsize=(4.6 * len(tasks), 2.9 * len(stats) + 2.4),
        dpi=dpi,
        squeeze=False,
        layout="constrained",
    )
    for col, task in enumerate(tasks):
        handles: dict[str, Any] = {}
        seeds: dict[str, set[int]] = {}
        for row, (stat, label) in enumerate(stats):
            ax = axes[row][col]
            for method in sorted({k[1] for k in curves if k[0] == task and k[2] == stat}, key=_algo_key):
                steps, mean, std, n = curves[(task, method, stat)]
                color = COLORS.get(method, "0.3")
                (line,) = ax.plot(
                    steps, mean, color=color, lw=1.5, marker="o" if len(steps) < 3 else None, ms=3
                )  # a lone window is visible too
                if n > 1:
                    ax.fill_between(steps, mean - std, mean + std, color=color, alpha=0.2, lw=0)
                handles.setdefault(method, line)
                seeds.setdefault(method, set()).add(n)
            if row == 0:
                ax.set_title(task, fontsize=13)
            if col == 0:
                ax.set_ylabel(label, fontsize=10)
            ax.tick_params(labelsize=9)
            ax.grid(alpha=0.3)
            ax.ticklabel_format(axis="x", style="sci", scilimits=(0, 3))
        axes[-1][col].set_xlabel("environment steps", fontsize=10)
        if handles:
            names = [
                f"{LABELS.get(m, m)} (n={'-'.join(str(k) for k in sorted({min(seeds[m]), max(seeds[m])}))})"
                for m in handles
            ]
            axes[-1][col].legend(
                list(handles.values()),
                names,
                fontsize=10,
                loc="upper center",
                bbox_to_anchor=(0.5, -0.32),
                frameon=False,
            )
    fig.suptitle(
        "Learner statistics over training (5k-step windows). Line: mean over the n seeds (legend) that "
        "reach the furthest logged step; band: ± 1 sample std (ddof = 1) over them (none for n = 1)",
        fontsize=13,
    )
    path = out / "diagnostics.png"
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path


def _interp_auc(steps: np.ndarray, values: np.ndarray, start: int, end: int) -> float:
    """Mean over [start, end] of the piecewise-linear curve through (steps, values)."""
    grid = np.unique(np.concatenate([steps[(steps > start) & (steps < end)], [start, end]]))
    v = np.interp(grid, steps, values)
    return float(np.sum((v[1:] + v[:-1]) * np.diff(grid)) / 2 / (end - start))


@dataclass
class Cell:
    task: str
    method: str
    runs: dict[int, dict[int, float]]  # seed -> env_step -> mean_return

    def at(self, step: int) -> np.ndarray:
        return np.array([r[step] for r in self.runs.values() if step in r and math.isfinite(r[step])])

    def complete(self, budget: int) -> list[int]:
        return sorted(s for s, r in self.runs.items() if max(r) >= budget)


def study_cells(out: Path) -> dict[tuple[str, str], Cell]:
    cells: dict[tuple[str, str], Cell] = {}
    for p in study_points(out):  # a row repeated by a resumed run counts once (the last)
        cell = cells.setdefault((p.task, p.algorithm), Cell(p.task, p.algorithm, {}))  # algorithm: the method
        cell.runs.setdefault(p.seed, {})[p.env_step] = p.mean_return
    return cells


def _k(step: int) -> str:
    """50000 -> '50k', 1500 -> '1.5k'."""
    return f"{step / 1000:g}k"


def _fmt(vals: np.ndarray, digits: int = 0) -> str:
    """'mean ± sample std (n)'; 'mean ± – (1)' for one value (the sample std needs two)."""
    from dac_ros.experiments.stats import sample_std

    if not len(vals):
        return "–"
    sd = sample_std(vals)
    return f"{vals.mean():.{digits}f} ± " + (f"{sd:.{digits}f}" if np.isfinite(sd) else "–") + f" ({len(vals)})"


def _auc(cell: Cell, budget: int, start: int, demo: float | None) -> np.ndarray:
    """Per complete seed: the mean evaluation return over [start, budget] (the area under the curve over
    its width) divided by the demonstrations' mean return."""
    out = []
    for seed in cell.complete(budget):
        r = cell.runs[seed]
        steps = np.array(sorted(s for s in r if s <= budget))
        out.append(_interp_auc(steps, np.array([r[s] for s in steps]), start, budget) / (demo or 1.0))
    return np.array(out)


def summary_markdown(
    out: Path,
    budget: int = 200_000,
    at: tuple[int, ...] = SUMMARY_STEPS,
    commands: list[str] | None = None,
    reference: str = "dac_plus",
    reps: int | None = None,
) -> str:
    """The generated part of README.md: returns at `at`, normalised AUC, IQM and mean with bootstrap CIs, the
    probability of improvement of `reference` (dac where the data has none of it) over each method, DAC's rank,
    seeds per cell. The same CSVs give the same text, byte for byte (no clock; the bootstrap is seeded)."""
    from dac_ros.experiments.plots import LABELS, _algo_key, _task_key
    from dac_ros.experiments.stats import BOOTSTRAP_REPS, stats_markdown

    cells = study_cells(out)
    tasks = sorted({t for t, _ in cells}, key=_task_key)
    methods = sorted({m for _, m in cells}, key=_algo_key)
    label = {**LABELS}
    lines = [f"Generated by `dac-study summary` from the CSVs of this folder (budget {budget:,} steps).", ""]
    lines += [
        "### Evaluation return, mean ± sample std (ddof = 1) over seeds (seeds)",
        "",
        "| task | method | " + " | ".join(_k(s) for s in at) + " | normalised AUC |",
        "|---|---|" + "---|" * (len(at) + 1),
    ]
    eval_start = {}
    for task in tasks:
        demo, _ = demo_return(task)
        first = min((min(r) for (t, _), c in cells.items() if t == task for r in c.runs.values()), default=0)
        eval_start[task] = first
        for method in methods:
            c = cells.get((task, method))
            if c is None:
                continue
            auc = _auc(c, budget, first, demo)
            lines.append(
                f"| {task} | {label.get(method, method)} | "
                + " | ".join(_fmt(c.at(s)) for s in at)
                + f" | {_fmt(auc, 2)} |"
            )
    lines += [
        "",
        f"Normalised AUC: per seed that reached {budget:,} steps, the area under its evaluation curve "
        f"(linear between evaluations) from the first evaluation (step {min(eval_start.values()):,}) to "
        f"{budget:,}, divided by that width (the mean return over training) and by the demonstrations' mean "
        "return (the shipped bag's, else Table 1's; 1.0 = demonstrator level all along); mean ± sample std "
        "(ddof = 1; – for one seed) over those seeds (seeds).",
    ]
    lines += stats_markdown(
        {k: c.runs for k, c in cells.items()},
        {t: demo_return(t)[0] for t in tasks},
        tasks,
        methods,
        at,
        budget,
        label,
        PAPER_TASKS,
        reference=reference,
        reps=BOOTSTRAP_REPS if reps is None else reps,
    )
    lines += [""]
    lines += [
        "### DAC's and DAC+'s rank",
        "",
        "At the latest step that DAC and every Fig. 1 baseline of the task reached, among those methods and "
        "the modern ones (DAC+, RLPD) that reached it too; a modern method not yet there is named in the last "
        "column and not ranked.",
        "",
        "| task | step | DAC's rank by mean return | DAC+'s rank by mean return | best | DAC's rank by AUC | "
        "not yet at the step |",
        "|---|---|---|---|---|---|---|",
    ]
    notes = []
    for task in tasks:
        fig1 = [m for m in methods if m in FIG1_METHODS and (task, m) in cells]
        if "dac" not in fig1 or len(fig1) < 2:
            lines.append(f"| {task} | – | – (DAC and at least one baseline needed) | – | – | – | – |")
            continue
        common = [
            s
            for s in sorted({s for m in fig1 for r in cells[(task, m)].runs.values() for s in r})
            if all(len(cells[(task, m)].at(s)) for m in fig1)
        ]
        if not common:
            lines.append(f"| {task} | – | – (no step every method reached) | – | – | – | – |")
            continue
        step = common[-1]
        modern = [m for m in methods if m in MODERN and (task, m) in cells]
        main = fig1 + [m for m in modern if len(cells[(task, m)].at(step))]
        behind = [label.get(m, m) for m in modern if m not in main]
        means = {m: float(cells[(task, m)].at(step).mean()) for m in main}
        order = sorted(main, key=lambda m: -means[m])
        rank = order.index("dac") + 1
        plus_rank = f"{order.index('dac_plus') + 1} of {len(main)}" if "dac_plus" in main else "–"
        demo, _ = demo_return(task)
        aucs = {m: _auc(cells[(task, m)], budget, eval_start[task], demo) for m in main}
        auc_rank = "–"
        if all(len(a) for a in aucs.values()):
            auc_order = sorted(main, key=lambda m: -float(aucs[m].mean()))
            auc_rank = f"{auc_order.index('dac') + 1} of {len(main)}"
        best = order[0]
        lines.append(
            f"| {task} | {_k(step)} | {rank} of {len(main)} | {plus_rank} | {label.get(best, best)} "
            f"({means[best]:.0f}) | {auc_rank} | {', '.join(behind) or '–'} |"
        )
        if rank != 1:
            notes.append(
                f"- {task}: DAC is not first at {_k(step)}; {label.get(best, best)} leads with "
                f"{means[best]:.0f} against DAC's {means['dac']:.0f}."
            )
    if notes:
        lines += ["", *notes]
    lines += [
        "",
        "### Seeds per cell (complete to the budget; + partial, with the last step of the furthest)",
        "",
        "| task | " + " | ".join(label.get(m, m) for m in methods) + " |",
        "|---|" + "---|" * len(methods),
    ]
    for task in tasks:
        row = []
        for m in methods:
            c = cells.get((task, m))
            if c is None:
                row.append("–")
                continue
            done = c.complete(budget)
            partial = [s for s in c.runs if s not in done]
            row.append(
                f"{len(done)}"
                + (f" + {len(partial)} (to {_k(max(max(c.runs[s]) for s in partial))})" if partial else "")
            )
        lines.append(f"| {task} | " + " | ".join(row) + " |")
    lines += _diagnostics_table(out, at, label)
    lines += [
        "",
        "Demonstrations' mean return per task (dashed in the figures): "
        + ", ".join(
            f"{t} {demo_return(t)[0]:.0f} ({demo_return(t)[1]})" for t in tasks if demo_return(t)[0] is not None
        )
        + ".",
    ]
    if commands:
        lines += ["", "### Commands", "", "```", *commands, "```"]
    return "\n".join(lines)


SUMMARY_STATS = (
    ("policy/log_std", "policy log std"),
    ("support/replay", "support on replay states"),
    ("kl_reward", "KL reward"),
    ("entropy", "entropy (SAC)"),
)
"""The learner statistics of the summary's diagnostics table (a subset of DIAGNOSTICS)."""


def _diagnostics_table(out: Path, at: tuple[int, ...], label: dict[str, str]) -> list[str]:
    """Markdown lines: per task, method and statistic of SUMMARY_STATS the mean over seeds (seeds) of the 5k-step
    window ending at each step of `at`; [] without train/ data."""
    curves = train_stats_curves(out)
    keys = sorted({(t, m, k) for t, m, k in curves if k in dict(SUMMARY_STATS)})
    if not keys:
        return []
    from dac_ros.experiments.plots import _algo_key, _task_key

    lines = [
        "",
        "### Learner statistics (`<task>/train/`; mean over seeds of the window ending at the step)",
        "",
        "| task | method | statistic | " + " | ".join(_k(s) for s in at) + " |",
        "|---|---|---|" + "---|" * len(at),
    ]
    order = [k for k, _ in SUMMARY_STATS]
    for t, m, k in sorted(keys, key=lambda x: (_task_key(x[0]), _algo_key(x[1]), order.index(x[2]))):
        steps, mean, _, n = curves[(t, m, k)]
        at_step = dict(zip(steps.tolist(), mean.tolist()))
        cells = [f"{at_step[s]:.3g} ({n})" if s in at_step else "–" for s in at]
        lines.append(f"| {t} | {label.get(m, m)} | {dict(SUMMARY_STATS)[k]} | " + " | ".join(cells) + " |")
    return lines


DEFAULT_COMMANDS = [
    "# the whole study (resumes; finished trials are skipped), then the figures and these tables",
    "dac-study --tasks all --methods all --seeds 0-4 --steps 200000 --order cheap-first",
    "dac-study plot && dac-study summary",
    "# any cell alone, e.g. POfD on Walker2d-v5, seed 3",
    "dac-study --tasks Walker2d-v5 --methods pofd --seeds 3 --steps 200000",
    "# a finished cell again, into another folder (a seed whose CSV here is complete counts as done)",
    "dac-study --tasks Hopper-v5 --methods dac --seeds 0-2 --steps 200000 --ensemble 3 \\\n"
    "    --out runs/repro --state runs/repro/state",
]


def write_summary(
    out: Path,
    budget: int = 200_000,
    at: tuple[int, ...] = SUMMARY_STEPS,
    commands: list[str] | None = None,
    reference: str = "dac_plus",
    reps: int | None = None,
    dpi: int = 100,
) -> Path:
    """Replace the part of <out>/README.md between the markers (created with them when absent); write
    <out>/profiles.png (`plot_profiles`)."""
    readme = out / "README.md"
    body = summary_markdown(out, budget, at, DEFAULT_COMMANDS if commands is None else commands, reference, reps)
    plot_profiles(out, budget, dpi)
    block = f"{BEGIN}\n{body}\n{END}"
    text = readme.read_text() if readme.exists() else "# The study of Fig. 1 and Fig. 2\n\n"
    if BEGIN in text and END in text:
        head, rest = text.split(BEGIN, 1)
        text = head + block + rest.split(END, 1)[1]
    else:
        text = text.rstrip("\n") + "\n\n" + block + "\n"
    out.mkdir(parents=True, exist_ok=True)
    readme.write_text(text)
    return readme
