"""The study's statistics (dac_ros.experiments.stats, `dac-study summary`) against rliable and against independent
numpy/scipy computations on fixed small tables: the IQM, the mean, their stratified-bootstrap CI bounds, the
probability of improvement, performance profiles; the sample std (ddof = 1) of every ±; the seeded bootstrap
(the summary byte for byte); the reference method's fallback; the curves' seed rule."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import scipy.stats
from rliable import library as rly
from rliable import metrics

from dac_ros.experiments import stats as st
from dac_ros.run.evaluation import EvaluationRecord, append_csv

# 5 seeds x 2 tasks, and 3 seeds x 2 tasks with ties against the first (1.0 and 0.3)
X = np.array([[0.9, 0.2], [1.1, 0.4], [0.7, 0.3], [1.3, 0.1], [1.0, 0.35]])
Y = np.array([[0.8, 0.3], [1.0, 0.3], [0.6, 0.5]])


def _rliable_ci(data, func, reps):
    """rliable's own call, numpy's global generator seeded as the summary says it is."""
    np.random.seed(st.BOOTSTRAP_SEED)
    _, ci = rly.get_interval_estimates({"k": data}, func, reps=reps)
    return np.asarray(ci["k"], dtype=float)


def test_iqm_and_mean_point_estimates_are_computed_by_hand():
    ten = np.sort(X, axis=None)  # 10 runs: the 25% trimmed mean drops int(2.5) = 2 at each end
    assert st.iqm(X) == pytest.approx(ten[2:8].mean()) == pytest.approx((0.3 + 0.35 + 0.4 + 0.7 + 0.9 + 1.0) / 6)
    assert st.mean(X) == pytest.approx((X[:, 0].mean() + X[:, 1].mean()) / 2)
    assert st.iqm(Y) == pytest.approx(np.sort(Y, axis=None)[1:5].mean())  # 6 runs: int(1.5) = 1 at each end
    three = np.array([[1.0], [2.0], [9.0]])
    assert st.iqm(three) == pytest.approx(4.0)  # 3 runs: nothing trimmed, the IQM is the mean
    fast = st._iqm_mean_fast(X)
    assert fast.tolist() == pytest.approx([metrics.aggregate_iqm(X), metrics.aggregate_mean(X)], rel=1e-12)


def test_iqm_and_mean_cis_are_rliables_stratified_bootstrap():
    reps = 3000
    iqm, mean = st.iqm_and_mean(X, reps=reps)
    want = _rliable_ci(X, lambda s: np.array([metrics.aggregate_iqm(s), metrics.aggregate_mean(s)]), reps)
    assert (iqm.low, iqm.high) == pytest.approx((want[0, 0], want[1, 0]), rel=1e-9)
    assert (mean.low, mean.high) == pytest.approx((want[0, 1], want[1, 1]), rel=1e-9)
    assert iqm.value == pytest.approx(metrics.aggregate_iqm(X)) and iqm.n == mean.n == 5
    assert iqm.low < iqm.value < iqm.high and mean.low < mean.value < mean.high

    # the same CI from a bootstrap written here: resample the seeds within each task (a stratified bootstrap),
    # its own generator, percentile bounds; agrees to the resampling noise
    rng = np.random.default_rng(7)
    idx = rng.integers(0, X.shape[0], size=(20_000, *X.shape))
    boot = X[idx, np.arange(X.shape[1])]  # (reps, seeds, tasks), each column from its own task
    means = boot.mean(axis=1).mean(axis=1)
    lo, hi = np.percentile(means, [2.5, 97.5])
    assert mean.low == pytest.approx(lo, abs=0.02) and mean.high == pytest.approx(hi, abs=0.02)


def test_probability_of_improvement_against_scipy_and_by_counting_pairs():
    by_hand = []
    for t in range(X.shape[1]):
        pairs = [(1.0 if a > b else 0.5 if a == b else 0.0) for a in X[:, t] for b in Y[:, t]]
        by_hand.append(np.mean(pairs))
    u = [scipy.stats.mannwhitneyu(X[:, t], Y[:, t], alternative="greater").statistic / (5 * 3) for t in range(2)]
    assert by_hand == pytest.approx(u)
    assert st.probability_of_improvement(X, Y) == pytest.approx(np.mean(by_hand))
    assert st._poi_fast(X, Y)[0] == pytest.approx(np.mean(by_hand), rel=1e-12)
    assert st.probability_of_improvement(Y, X) == pytest.approx(1 - np.mean(by_hand))  # ties split evenly
    assert st.probability_of_improvement(X, X) == pytest.approx(0.5)


def test_probability_of_improvement_ci_is_rliables_independent_bootstrap():
    reps = 400  # scipy's Mann-Whitney U inside rliable's own call is slow
    got = st.improvement(X, Y, reps=reps)
    want = _rliable_ci((X, Y), metrics.probability_of_improvement, reps)
    assert (got.low, got.high) == pytest.approx((want[0, 0], want[1, 0]), rel=1e-9)
    assert got.n == 3 and got.low <= got.value <= got.high
    one_task = st.improvement(X[:, :1], Y[:, :1], reps=reps)
    assert one_task.value == pytest.approx(
        scipy.stats.mannwhitneyu(X[:, 0], Y[:, 0], alternative="greater").statistic / 15
    )


def test_bootstrap_is_seeded_and_leaves_the_callers_generator_alone():
    np.random.seed(123)
    before = np.random.get_state()[1].copy()
    a = st.iqm_and_mean(X, reps=500)
    b = st.iqm_and_mean(X, reps=500)
    assert a == b
    assert np.array_equal(np.random.get_state()[1], before)  # the caller's stream is where it was
    np.random.seed(999)  # whatever the caller did with the global generator, the same interval
    assert st.iqm_and_mean(X, reps=500) == a
    with st.seeded(st.BOOTSTRAP_SEED + 1):  # another seed gives other bounds: the seed is what fixes them
        _, ci = rly.get_interval_estimates({"k": X}, st._iqm_mean_fast, reps=500)
    assert (ci["k"][0, 1], ci["k"][1, 1]) != (a[1].low, a[1].high)


def test_sample_std_has_ddof_1():
    v = [101.0, 111.0, 121.0]
    assert st.sample_std(v) == pytest.approx(np.sqrt(((101 - 111) ** 2 + 0 + (121 - 111) ** 2) / (3 - 1)))
    assert st.sample_std(v) == pytest.approx(10.0) and st.sample_std(v) != pytest.approx(np.std(v))
    assert np.isnan(st.sample_std([5.0]))
    two = np.array([[1.0, 3.0], [2.0, 7.0]])
    assert st.sample_std(two, axis=0).tolist() == pytest.approx([np.sqrt(0.5), np.sqrt(8.0)])
    assert np.isnan(st.sample_std(np.array([[1.0, 2.0]]), axis=0)).all()


def test_matrix_takes_the_first_n_seeds_of_every_task():
    per_task = [{0: 1.0, 1: 2.0, 3: 4.0}, {2: 5.0, 0: 6.0}]  # 3 and 2 seeds -> seeds 0-1 and 0, 2
    m = st.matrix(per_task)
    assert m.shape == (2, 2) and m[:, 0].tolist() == [1.0, 2.0] and m[:, 1].tolist() == [6.0, 5.0]
    assert st.matrix([{0: 1.0}, {}]) is None
    assert st.task_scores({0: {10: 50.0, 20: 100.0}, 1: {10: float("nan")}, 2: {20: 25.0}}, 20, 50.0) == {
        0: 2.0,
        2: 0.5,
    }


def test_reference_method_defaults_to_dac_plus_and_falls_back_to_dac():
    assert st.REFERENCE == "dac_plus"
    assert st.reference_method(["dac", "sac", "dac_plus"]) == "dac_plus"
    assert st.reference_method(["dac", "sac"]) == "dac"
    assert st.reference_method(["dac", "sac"], "sac") == "sac"
    assert st.reference_method(["sac"]) is None


def test_profile_is_rliables_score_distribution():
    taus = np.linspace(0, 1.5, 16)
    prof, band = st.profile(X, taus, reps=300)
    np.random.seed(st.BOOTSTRAP_SEED)
    want, want_ci = rly.create_performance_profile({"k": X}, taus, reps=300)
    assert prof.tolist() == pytest.approx(want["k"].tolist())
    assert np.allclose(band, np.asarray(want_ci["k"])) and band.shape == (2, len(taus))
    assert (band[0] <= prof).all() and (prof <= band[1]).all()
    assert prof.tolist() == pytest.approx([(X > t).mean() for t in taus])  # the fraction of runs above tau


# ---- the summary on a hand-written study -----------------------------------------------------------------


def _write(out: Path, task: str, method: str, seed: int, curve: dict[int, float]):
    for step, value in curve.items():
        append_csv(
            out / task / f"{method}_s{seed}.csv",
            EvaluationRecord(task, method, seed, step, step, [value, value], "abc"),
        )


def _study(out: Path, with_plus: bool = False):
    from dac_ros.experiments.plan import PAPER_TASKS
    from dac_ros.experiments.report import demo_return

    for i, task in enumerate(PAPER_TASKS):
        demo = demo_return(task)[0]
        for seed in range(3):
            _write(out, task, "dac", seed, {10_000: 0.1 * demo, 20_000: ([0.5, 0.6, 1.5][seed] + 0.01 * i) * demo})
            _write(out, task, "sac", seed, {10_000: 0.1 * demo, 20_000: [0.4, 0.65, 0.8][seed] * demo})
            if with_plus:
                _write(out, task, "dac_plus", seed, {10_000: 0.1 * demo, 20_000: (0.9 + 0.1 * seed) * demo})
    _write(out, "Hopper-v5", "dac", 3, {10_000: 0.9 * demo_return("Hopper-v5")[0]})  # a seed behind


def test_summary_tables_normalise_by_the_bag_mean_and_name_the_reference(tmp_path):
    from dac_ros.experiments.report import summary_markdown

    out = tmp_path / "study"
    _study(out)
    text = summary_markdown(out, budget=20_000, at=(10_000, 20_000), reps=500)
    # over the five tasks at 20k: 15 runs [0.5, 0.6, 1.5][seed] + 0.01 task; the 25% trimmed mean drops
    # int(3.75) = 3 runs at each end
    runs = np.sort([v + 0.01 * i for v in (0.5, 0.6, 1.5) for i in range(5)])
    agg = next(line for line in text.splitlines() if line.startswith("| DAC | ")).split(" | ")
    # | method | IQM 10k | IQM 20k | mean 10k | mean 20k |
    assert agg[2].startswith(f"{runs[3:12].mean():.2f} [") and agg[4].startswith(f"{runs.mean():.2f} [")
    assert agg[1].startswith("0.10 [") or agg[1].startswith("0.10 (")  # every run 0.1 at 10k
    assert all(c.endswith("(n=3)") for c in agg[1:4])
    per_task = text.split("Per task:")[1].split("### Probability")[0]
    hopper = next(line for line in per_task.splitlines() if line.startswith("| Hopper-v5 | DAC | ")).split(" | ")
    # 10k: seeds 0-2 at 0.1 and seed 3 at 0.9: the IQM of 4 drops one at each end (0.1), the mean is 0.3
    assert hopper[2].startswith("0.10 [") and hopper[4].startswith("0.30 [") and hopper[2].endswith("(n=4)")
    assert (
        "### Probability of improvement of DAC over each method at 20k (reference `dac`: the requested "
        "reference `dac_plus` has no cells yet)" in text
    )
    poi = next(line for line in text.split("### Probability")[1].splitlines() if line.startswith("| SAC | "))
    # Hopper-v5: DAC 0.5, 0.6, 1.5 against SAC 0.4, 0.65, 0.8 -> pairs won 1 + 1 + 3 of 9
    assert poi.split(" | ")[1].startswith(f"{5 / 9:.2f} [")

    plus = tmp_path / "plus"
    _study(plus, with_plus=True)
    from dac_ros.experiments.plots import LABELS

    name = LABELS.get("dac_plus", "dac_plus")
    text = summary_markdown(plus, budget=20_000, at=(20_000,), reps=500)
    assert f"### Probability of improvement of {name} over each method at 20k (reference `dac_plus`)" in text
    rows = [line for line in text.split("### Probability of improvement")[1].splitlines() if line.startswith("| ")]
    assert rows[0].startswith("| method | Hopper-v5 | HalfCheetah-v5 |") and rows[0].endswith("| over the 5 tasks |")
    dac_row = next(r for r in rows if r.startswith("| DAC | "))
    # Hopper-v5: dac_plus 0.9, 1.0, 1.1 against DAC 0.5, 0.6, 1.5 -> 2 + 2 + 2 of 9
    assert dac_row.split(" | ")[1].startswith(f"{6 / 9:.2f} [")
    assert not any(r.startswith(f"| {name} | ") for r in rows[2:])  # the reference is not its own row
    text_dac = summary_markdown(plus, budget=20_000, at=(20_000,), reps=500, reference="dac")
    assert "(reference `dac`)" in text_dac


def test_summary_and_profiles_are_the_same_byte_for_byte(tmp_path):
    from dac_ros.experiments.report import write_summary

    out = tmp_path / "study"
    _study(out)
    first = write_summary(out, 20_000, (20_000,), reps=300).read_text()
    png = (out / "profiles.png").read_bytes()
    np.random.seed(42)  # the caller's generator state does not matter
    assert write_summary(out, 20_000, (20_000,), reps=300).read_text() == first
    assert (out / "profiles.png").read_bytes() == png
    assert "Generated by `dac-study summary`" in first and "UTC" not in first  # no clock in the text


def test_study_curves_average_only_seeds_that_reach_the_last_step(tmp_path):
    from dac_ros.experiments.plots import aggregate, seed_count
    from dac_ros.experiments.report import study_points

    out = tmp_path / "study"
    _study(out)
    curves = {(c.task, c.algorithm): c for c in aggregate(study_points(out))}
    dac = curves[("Hopper-v5", "dac")]  # seed 3 stops at 10k, seeds 0-2 reach 20k
    assert dac.seeds == (0, 1, 2) and dac.behind == (3,) and dac.n_seeds.tolist() == [3, 3]
    from dac_ros.experiments.report import demo_return

    assert dac.mean[0] == pytest.approx(0.1 * demo_return("Hopper-v5")[0])  # not pulled up by seed 3's 0.9
    assert seed_count(dac) == "n=3 seeds, +1 behind, not drawn"


def test_figures_say_what_line_and_band_are(tmp_path, monkeypatch):
    import matplotlib.figure

    from dac_ros.experiments.report import plot_study

    titles = {}
    real = matplotlib.figure.Figure.savefig

    def spy(self, path, *args, **kwargs):
        titles[Path(path).name] = self._suptitle.get_text().replace("\n", " ") if self._suptitle else ""
        return real(self, path, *args, **kwargs)

    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", spy)
    out = tmp_path / "study"
    _study(out)
    plot_study(out)
    assert set(titles) == {"fig1.png", "profiles.png"}
    assert "line: mean over the n seeds" in titles["fig1.png"] and "sample std (ddof = 1)" in titles["fig1.png"]
    assert "band: 95% stratified-bootstrap CI" in titles["profiles.png"]
