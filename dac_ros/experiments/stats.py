"""The study's statistics, with the rliable package: normalised scores, the interquartile mean (IQM) and the
mean with stratified-bootstrap 95% confidence intervals, the probability of improvement of a reference method
over each other one, and performance profiles (`profiles.png`); the sample standard deviation of the tables' ±.

A score is one seed's evaluation return at a step divided by the demonstrations' mean return of its task (the
shipped bag's recorded mean, else Table 1's: `dac_ros.experiments.study.demo_return`, the same divisor as the summary's
normalised AUC), so 1.0 is demonstrator level. A score matrix is (seeds x tasks), rliable's layout. Per task it
holds every seed with an evaluation at the step; over several tasks the first n seeds (by seed number) of each
task, n the fewest any task has at the step (rliable's matrices hold one count of runs per task).

Reproducible byte for byte: rliable's stratified bootstrap draws its resamples from numpy's global generator
(`np.random.choice`), so every estimate seeds it with BOOTSTRAP_SEED first (and restores the caller's state after),
and each estimate depends only on its own scores. The point estimates are rliable's metrics
(`aggregate_iqm`, `aggregate_mean`, `probability_of_improvement`); inside the bootstrap the same statistics are
computed by the numpy equivalents here (tests/test_study_stats.py checks that they agree), 10-50x faster than
scipy's trim_mean and Mann-Whitney U on these small tables.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import overload

import numpy as np

BOOTSTRAP_REPS = 10_000
"""Bootstrap resamples of every IQM, mean and probability-of-improvement CI."""
PROFILE_REPS = 2_000
"""Bootstrap resamples of the performance profiles' bands (rliable's default for profiles)."""
BOOTSTRAP_SEED = 0
"""numpy's global generator is seeded with this before every estimate."""
CI_SIZE = 0.95
REFERENCE = "dac_plus"
"""The default reference method of the probability-of-improvement table (dac when the data has no dac_plus)."""
FALLBACK_REFERENCE = "dac"


@overload
def sample_std(values: Sequence[float] | np.ndarray, axis: None = None) -> float: ...
@overload
def sample_std(values: Sequence[float] | np.ndarray, axis: int) -> np.ndarray: ...
def sample_std(values: Sequence[float] | np.ndarray, axis: int | None = None) -> float | np.ndarray:
    """The sample standard deviation (ddof = 1); NaN with fewer than 2 values."""
    v = np.asarray(values, dtype=float)
    n = v.size if axis is None else v.shape[axis]
    if n < 2:
        return np.full(np.delete(v.shape, axis) if axis is not None else (), np.nan)[()]
    return v.std(axis=axis, ddof=1)


@contextlib.contextmanager
def seeded(seed: int = BOOTSTRAP_SEED) -> Iterator[None]:
    """numpy's global generator seeded with `seed` inside, the caller's state restored after."""
    state = np.random.get_state()
    np.random.seed(seed)
    try:
        yield
    finally:
        np.random.set_state(state)


def iqm(scores: np.ndarray) -> float:
    """rliable's IQM: the 25% trimmed mean over every run and task (nothing is trimmed below 4 values)."""
    from rliable import metrics

    return float(metrics.aggregate_iqm(scores))


def mean(scores: np.ndarray) -> float:
    """rliable's mean: the mean over tasks of each task's mean over runs."""
    from rliable import metrics

    return float(metrics.aggregate_mean(scores))


def probability_of_improvement(x: np.ndarray, y: np.ndarray) -> float:
    """rliable's P(X > Y): per task the probability that a run of X scores above a run of Y (ties 1/2, the
    Mann-Whitney U over n_x n_y), averaged over the tasks."""
    from rliable import metrics

    return float(metrics.probability_of_improvement(x, y))


def _iqm_mean_fast(scores: np.ndarray) -> np.ndarray:
    """[IQM, mean] as `iqm` and `mean` compute them (scipy's trim_mean cuts int(0.25 n) values at each end)."""
    v = np.sort(scores, axis=None)
    k = int(0.25 * v.size)
    return np.array([v[k : v.size - k].mean(), scores.mean(axis=0).mean()])


def _poi_fast(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """[P(X > Y)] as `probability_of_improvement` computes it."""
    gt = (x[:, None, :] > y[None, :, :]).mean(axis=(0, 1))
    eq = (x[:, None, :] == y[None, :, :]).mean(axis=(0, 1))
    return np.array([(gt + 0.5 * eq).mean()])


@dataclass(frozen=True)
class Estimate:
    value: float
    low: float
    high: float
    n: int
    """Seeds per task behind it (the fewest of the two methods for a probability of improvement)."""

    def fmt(self, digits: int = 2) -> str:
        if self.low == self.high == self.value and self.n < 2:
            return f"{self.value:.{digits}f} (n={self.n})"
        return f"{self.value:.{digits}f} [{self.low:.{digits}f}, {self.high:.{digits}f}] (n={self.n})"


def _interval(
    data: np.ndarray | tuple[np.ndarray, np.ndarray], func: Callable[..., np.ndarray], reps: int
) -> np.ndarray:
    """rliable's stratified (independent, for a pair) percentile bootstrap CI of `func`: (2, k), seeded."""
    from rliable import library as rly

    with seeded():
        _, ci = rly.get_interval_estimates({"x": data}, func, reps=reps, confidence_interval_size=CI_SIZE)
    return np.asarray(ci["x"], dtype=float)


def iqm_and_mean(scores: np.ndarray, reps: int = BOOTSTRAP_REPS) -> tuple[Estimate, Estimate]:
    """The IQM and the mean of a (seeds x tasks) score matrix, each with its stratified-bootstrap 95% CI."""
    scores = np.asarray(scores, dtype=float)
    n = scores.shape[0]
    point = (iqm(scores), mean(scores))
    if n < 2:  # one seed: every resample is the point itself
        return tuple(Estimate(p, p, p, n) for p in point)  # type: ignore[return-value]
    ci = _interval(scores, _iqm_mean_fast, reps)
    return Estimate(point[0], ci[0, 0], ci[1, 0], n), Estimate(point[1], ci[0, 1], ci[1, 1], n)


def improvement(x: np.ndarray, y: np.ndarray, reps: int = BOOTSTRAP_REPS) -> Estimate:
    """P(X > Y) of two (seeds x tasks) matrices with rliable's stratified independent bootstrap 95% CI (each
    method's seeds resampled on their own, within each task)."""
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    p = probability_of_improvement(x, y)
    ci = _interval((x, y), _poi_fast, reps)
    return Estimate(p, float(ci[0, 0]), float(ci[1, 0]), min(x.shape[0], y.shape[0]))


def task_scores(runs: Mapping[int, Mapping[int, float]], step: int, demo: float | None) -> dict[int, float]:
    """{seed: return at `step` / demo} of the seeds with a finite return there."""
    return {s: r[step] / (demo or 1.0) for s, r in sorted(runs.items()) if step in r and np.isfinite(r[step])}


def matrix(per_task: Sequence[Mapping[int, float]]) -> np.ndarray | None:
    """(seeds x tasks): per task the first n seeds (by seed number), n the fewest any task has; None if a task
    has none."""
    n = min((len(t) for t in per_task), default=0)
    if n == 0:
        return None
    return np.array([[t[s] for s in sorted(t)[:n]] for t in per_task]).T


def cell_matrix(scores: Mapping[int, float]) -> np.ndarray:
    """(seeds x 1) matrix of one (task, method) cell of `scores_at` (which keeps only cells with a seed)."""
    mat = matrix([scores])
    if mat is None:
        raise ValueError("a (task, method) cell without seeds")
    return mat


def reference_method(methods: Sequence[str], reference: str = REFERENCE) -> str | None:
    """`reference` when the data has it, else dac (the fallback), else None."""
    if reference in methods:
        return reference
    return FALLBACK_REFERENCE if FALLBACK_REFERENCE in methods else None


def profile(scores: np.ndarray, taus: np.ndarray, reps: int = PROFILE_REPS) -> tuple[np.ndarray, np.ndarray]:
    """rliable's score distribution of a (seeds x tasks) matrix at `taus` (the fraction of runs scoring above
    each tau) and its stratified-bootstrap 95% band (2, len(taus)), seeded."""
    from rliable import library as rly

    def fraction_above(s: np.ndarray, t: np.ndarray) -> np.ndarray:
        return (s.reshape(-1, 1) > t.reshape(1, -1)).mean(axis=0)

    with seeded():
        prof, ci = rly.create_performance_profile(
            {"x": np.asarray(scores, dtype=float)},
            taus,
            custom_profile_func=fraction_above,
            reps=reps,
            confidence_interval_size=CI_SIZE,
        )
    return np.asarray(prof["x"], dtype=float), np.asarray(ci["x"], dtype=float)


def plot_profiles(
    panels: Sequence[tuple[str, Mapping[str, np.ndarray]]],
    out,
    *,
    dpi: int = 100,
    title: str = "",
    reps: int = PROFILE_REPS,
):
    """profiles.png: per panel (a title and {method: score matrix}) each method's score distribution (line) with
    its 95% stratified-bootstrap band, the demonstrators' level (score 1) dotted. Returns the path."""
    from pathlib import Path

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from dac_ros.experiments.plots import COLORS, LABELS

    top = max((float(np.max(m)) for _, d in panels for m in d.values()), default=1.0)
    taus = np.linspace(0.0, max(1.25, 1.05 * top), 121)
    ncols = min(len(panels), 3)
    nrows = -(-len(panels) // ncols)
    fig, axes = plt.subplots(
        nrows, ncols, figsize=(4.8 * ncols, 3.9 * nrows), dpi=dpi, squeeze=False, layout="constrained"
    )
    for ax in axes.flat[len(panels) :]:
        ax.set_visible(False)
    for ax, (name, by_method) in zip(axes.flat, panels):
        for method, scores in by_method.items():
            prof, band = profile(scores, taus, reps)
            color = COLORS.get(method, "0.3")
            ax.plot(
                taus,
                prof,
                color=color,
                lw=1.6,
                label=f"{LABELS.get(method, method)} (n={scores.shape[0]} x {scores.shape[1]})",
            )
            ax.fill_between(taus, band[0], band[1], color=color, alpha=0.18, lw=0)
        ax.axvline(1.0, color="0.35", ls=":", lw=1.0)
        ax.set_title(name, fontsize=10)
        ax.set_xlabel("normalised score tau (return / demonstrations' mean)", fontsize=8)
        ax.set_ylabel("fraction of runs with score > tau", fontsize=8)
        ax.set_ylim(-0.02, 1.02)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.2), ncol=2, frameon=False)
    fig.suptitle(
        (title + "\n" if title else "") + "line: fraction of runs (seeds x tasks, n in the legend) above "
        f"tau; band: 95% stratified-bootstrap CI ({reps:,} resamples, seed {BOOTSTRAP_SEED})",
        fontsize=9,
    )
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=dpi, metadata={"Software": None})
    plt.close(fig)
    return out


# ---- the summary's tables and profiles.png from a study's cells -------------------------------------------

Runs = Mapping[tuple[str, str], Mapping[int, Mapping[int, float]]]
"""{(task, method): {seed: {env_step: mean evaluation return}}}, e.g. dac_ros.experiments.study.study_cells' runs."""


def _k(step: int) -> str:
    return f"{step / 1000:g}k"


def scores_at(runs: Runs, demos: Mapping[str, float | None], step: int) -> dict[tuple[str, str], dict[int, float]]:
    """{(task, method): {seed: normalised score at `step`}} of the cells with at least one seed there."""
    out = {}
    for (task, method), by_seed in runs.items():
        s = task_scores(by_seed, step, demos.get(task))
        if s:
            out[(task, method)] = s
    return out


def aggregate_matrices(
    scores: Mapping[tuple[str, str], Mapping[int, float]], tasks: Sequence[str], methods: Sequence[str]
) -> dict[str, np.ndarray]:
    """{method: (seeds x tasks) matrix over `tasks`} of the methods with scores on every one of them."""
    out = {}
    for m in methods:
        if all((t, m) in scores for t in tasks):
            mat = matrix([scores[(t, m)] for t in tasks])
            if mat is not None:
                out[m] = mat
    return out


def stats_markdown(
    runs: Runs,
    demos: Mapping[str, float | None],
    tasks: Sequence[str],
    methods: Sequence[str],
    at: Sequence[int],
    budget: int,
    labels: Mapping[str, str],
    paper_tasks: Sequence[str],
    *,
    reference: str = REFERENCE,
    reps: int = BOOTSTRAP_REPS,
) -> list[str]:
    """Markdown lines of the summary: IQM and mean with 95% CIs per task and over `paper_tasks` at each step of
    `at`, and the probability of improvement of the reference method over each other one at `budget`."""
    label = {m: labels.get(m, m) for m in methods}
    per_step = {s: scores_at(runs, demos, s) for s in at}
    agg_tasks = [t for t in paper_tasks if t in tasks]

    def cell(est: Estimate | None) -> str:
        return est.fmt() if est is not None else "–"

    lines = [
        "",
        "### Normalised score: IQM and mean with 95% stratified-bootstrap CIs (rliable)",
        "",
        "Score: a seed's evaluation return at the step divided by the demonstrations' mean return of its task "
        "(the divisor of the normalised AUC; 1.0 = demonstrator level). IQM: rliable's interquartile mean, the "
        "25% trimmed mean over all runs (with fewer than 4 runs nothing is trimmed and it is the mean). "
        f"[low, high]: rliable's stratified percentile bootstrap, {reps:,} resamples of the seeds within each "
        f"task, numpy's global generator seeded with {BOOTSTRAP_SEED} before every estimate; n: seeds per task.",
        "",
    ]
    if agg_tasks:
        lines += [
            f"Over the {len(agg_tasks)} tasks ({', '.join(agg_tasks)}), the methods with seeds on every one: "
            "per task its first n seeds (by seed number), n the fewest any of the tasks has at the step.",
            "",
            "| method | "
            + " | ".join(f"IQM {_k(s)}" for s in at)
            + " | "
            + " | ".join(f"mean {_k(s)}" for s in at)
            + " |",
            "|---|" + "---|" * (2 * len(at)),
        ]
        agg = {s: aggregate_matrices(per_step[s], agg_tasks, methods) for s in at}
        for m in methods:
            if not any(m in agg[s] for s in at):
                continue
            est = {s: iqm_and_mean(agg[s][m], reps) if m in agg[s] else (None, None) for s in at}
            lines.append(
                f"| {label[m]} | "
                + " | ".join(cell(est[s][0]) for s in at)
                + " | "
                + " | ".join(cell(est[s][1]) for s in at)
                + " |"
            )
        lines.append("")
    lines += [
        "Per task:",
        "",
        "| task | method | "
        + " | ".join(f"IQM {_k(s)}" for s in at)
        + " | "
        + " | ".join(f"mean {_k(s)}" for s in at)
        + " |",
        "|---|---|" + "---|" * (2 * len(at)),
    ]
    for t in tasks:
        for m in methods:
            if not any((t, m) in per_step[s] for s in at):
                continue
            est = {
                s: iqm_and_mean(cell_matrix(per_step[s][(t, m)]), reps) if (t, m) in per_step[s] else (None, None)
                for s in at
            }
            lines.append(
                f"| {t} | {label[m]} | "
                + " | ".join(cell(est[s][0]) for s in at)
                + " | "
                + " | ".join(cell(est[s][1]) for s in at)
                + " |"
            )

    present = sorted({m for (_, m) in runs}, key=list(methods).index)
    ref = reference_method(present, reference)
    lines += [""]
    if ref is None:
        return lines + [
            f"### Probability of improvement at {_k(budget)}",
            "",
            f"– (neither `{reference}` nor `{FALLBACK_REFERENCE}` has cells: no reference method)",
        ]
    why = (
        f"reference `{ref}`"
        if ref == reference
        else f"reference `{ref}`: the requested reference `{reference}` has no cells yet"
    )
    scores = per_step.get(budget) or scores_at(runs, demos, budget)
    cols = [t for t in tasks if (t, ref) in scores]
    lines += [
        f"### Probability of improvement of {label.get(ref, ref)} over each method at {_k(budget)} ({why})",
        "",
        f"P({label.get(ref, ref)} > method): the probability that a seed of {label.get(ref, ref)} scores above "
        "a seed of the method, ties counted 1/2 (rliable's probability_of_improvement, the Mann-Whitney U over "
        "n_x n_y); over the tasks, the mean of the per-task probabilities (first n seeds per task as above). "
        f"[low, high]: rliable's stratified independent bootstrap ({reps:,} resamples, each method's seeds "
        "resampled on their own within each task, seeded as above); n: the fewer seeds of the two; 0.5: no "
        "difference.",
        "",
    ]
    agg_cols = bool(agg_tasks) and all((t, ref) in scores for t in agg_tasks)
    lines += [
        "| method | " + " | ".join(cols) + (f" | over the {len(agg_tasks)} tasks" if agg_cols else "") + " |",
        "|---|" + "---|" * (len(cols) + agg_cols),
    ]
    ref_agg = matrix([scores[(t, ref)] for t in agg_tasks]) if agg_cols else None
    for m in methods:
        if m == ref or not any((t, m) in scores for t in cols):
            continue
        row = [
            cell(improvement(cell_matrix(scores[(t, ref)]), cell_matrix(scores[(t, m)]), reps))
            if (t, m) in scores
            else "–"
            for t in cols
        ]
        if agg_cols:
            other = aggregate_matrices(scores, agg_tasks, [m]).get(m)
            assert ref_agg is not None  # every task of agg_tasks has a cell of ref
            row.append(cell(improvement(ref_agg, other, reps)) if other is not None else "–")
        lines.append(f"| {label[m]} | " + " | ".join(row) + " |")
    return lines


def write_profiles(
    runs: Runs,
    demos: Mapping[str, float | None],
    tasks: Sequence[str],
    methods: Sequence[str],
    step: int,
    paper_tasks: Sequence[str],
    out,
    *,
    dpi: int = 100,
    reps: int = PROFILE_REPS,
):
    """profiles.png at `step`: over `paper_tasks` (the methods with seeds on every one) and one panel per task
    (the same methods); None when no method has seeds on every task."""
    scores = scores_at(runs, demos, step)
    agg_tasks = [t for t in paper_tasks if t in tasks]
    agg = aggregate_matrices(scores, agg_tasks, methods)
    if not agg:
        return None
    panels = [(f"over the {len(agg_tasks)} tasks, {_k(step)}", agg)]
    panels += [(f"{t}, {_k(step)}", {m: cell_matrix(scores[(t, m)]) for m in agg}) for t in agg_tasks]
    return plot_profiles(
        panels,
        out,
        dpi=dpi,
        reps=reps,
        title=f"Performance profiles: normalised score at {_k(step)} (return / demonstrations' mean)",
    )
