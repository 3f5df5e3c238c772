"""Learning-curve PNGs (dac_ros.experiments.plots) from evaluation CSVs written by dac_ros.run.evaluation."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from dac_ros.experiments.plots import (
    PlotError,
    aggregate,
    main,
    plot_learning_curves,
    read_points,
    relabel,
    seed_count,
    summary_table,
)
from dac_ros.run.evaluation import EvaluationRecord, append_csv

ROOT = Path(__file__).resolve().parent.parent


def _write_results(tmp_path: Path) -> list[Path]:
    """Two tasks; DAC with 3 seeds and SAC with 2 on Hopper, DAC with 2 seeds on Walker2d."""
    paths = []
    for task, algo, seeds in (("Hopper-v5", "dac", 3), ("Hopper-v5", "sac", 2), ("Walker2d-v5", "dac", 2)):
        path = tmp_path / f"{task}_{algo}.csv"
        for seed in range(seeds):
            for k, step in enumerate((10_000, 20_000, 30_000)):
                returns = [100.0 * (k + 1) + 10 * seed + i for i in range(3)]
                append_csv(path, EvaluationRecord(task, algo, seed, step, 10 * k + 1, returns, "abc"))
        paths.append(path)
    return paths


def test_aggregate_mean_and_sample_std_over_seeds(tmp_path):
    paths = _write_results(tmp_path)
    curves = {(c.task, c.algorithm): c for c in aggregate(p for path in paths for p in read_points(path))}
    c = curves[("Hopper-v5", "dac")]
    assert c.steps.tolist() == [10_000, 20_000, 30_000] and c.seeds == (0, 1, 2) and c.behind == ()
    # mean_return of step 10k for seeds 0, 1, 2: 101, 111, 121 -> sample std sqrt((100 + 0 + 100) / 2) = 10
    assert c.mean[0] == pytest.approx(111.0) and c.std[0] == pytest.approx(10.0)
    assert c.std[0] == pytest.approx(np.std([101.0, 111.0, 121.0], ddof=1))  # not numpy's default ddof=0 (8.16)
    assert c.n_seeds.tolist() == [3, 3, 3]
    one = aggregate([p for p in read_points(paths[1]) if p.seed == 0])[0]  # one seed: no spread to report
    assert one.seeds == (0,) and np.isnan(one.std).all() and np.isfinite(one.mean).all()


def test_png_written_with_expected_size(tmp_path):
    out = plot_learning_curves(_write_results(tmp_path), tmp_path / "curves.png", dpi=100, panel_size=(4.0, 3.0))
    img = Image.open(out)
    assert img.format == "PNG" and img.size == (800, 300)  # 2 tasks side by side, 4x3 in at 100 dpi
    px = np.asarray(img.convert("RGB"))
    assert len(np.unique(px.reshape(-1, 3), axis=0)) > 50  # curves, shading, text: not a blank canvas


def test_cli(tmp_path):
    paths = _write_results(tmp_path)
    out = tmp_path / "cli.png"
    r = subprocess.run(
        [sys.executable, "-m", "dac_ros.experiments.plots", *map(str, paths), "-o", str(out), "--dpi", "50"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 0, r.stderr
    assert Image.open(out).size == (450, 175)  # default panels 4.5 x 3.5 in


def test_label_draws_a_variant_apart_from_its_algorithm(tmp_path, capsys):
    paths = _write_results(tmp_path)
    variant = tmp_path / "Hopper-v5_dacreg.csv"
    append_csv(variant, EvaluationRecord("Hopper-v5", "dac", 0, 10_000, 1, [5.0], "abc"))
    labels = {"dacreg": "DAC+reg"}
    points = [p for path in [*paths, variant] for p in relabel(read_points(path), path, labels)]
    curves = {(c.task, c.algorithm): c for c in aggregate(points)}
    assert curves[("Hopper-v5", "DAC+reg")].mean.tolist() == [5.0]
    assert curves[("Hopper-v5", "dac")].seeds == (0, 1, 2)  # the variant's seed 0 is not merged into DAC's
    assert main([*map(str, paths), str(variant), "-o", str(tmp_path / "v.png"), "--label", "dacreg=DAC+reg"]) == 0
    assert main([str(variant), "-o", str(tmp_path / "w.png"), "--label", "dacreg"]) == 2
    assert "expected PATTERN=NAME" in capsys.readouterr().err


def test_a_curve_averages_only_the_seeds_that_reach_its_last_step(tmp_path):
    paths = _write_results(tmp_path)  # Hopper DAC: seeds 0-2 at 10k, 20k, 30k
    for seed in (0, 1):  # two seeds run on to 40k; seed 2 stays behind at 30k
        append_csv(paths[0], EvaluationRecord("Hopper-v5", "dac", seed, 40_000, 1, [500.0 + seed], "abc"))
    append_csv(paths[1], EvaluationRecord("Hopper-v5", "sac", 0, 20_000, 1, [float("nan")], "abc"))  # a gap
    curves = {(c.task, c.algorithm): c for c in aggregate(p for path in paths for p in read_points(path))}
    dac = curves[("Hopper-v5", "dac")]
    assert dac.seeds == (0, 1) and dac.behind == (2,)
    assert dac.steps.tolist() == [10_000, 20_000, 30_000, 40_000] and dac.n_seeds.tolist() == [2, 2, 2, 2]
    # every point is the mean of seeds 0 and 1 only: 10k -> (101 + 111) / 2, not the 3-seed 111
    assert dac.mean.tolist() == pytest.approx([106.0, 206.0, 306.0, 500.5])
    assert dac.std[0] == pytest.approx(np.std([101.0, 111.0], ddof=1))
    assert seed_count(dac) == "n=2 seeds, +1 behind, not drawn"
    sac = curves[("Hopper-v5", "sac")]  # seed 0 has no finite 20k: that step is left out for both seeds
    assert sac.seeds == (0, 1) and sac.steps.tolist() == [10_000, 30_000]
    assert seed_count(sac) == "n=2 seeds" and seed_count(curves[("Walker2d-v5", "dac")]) == "n=2 seeds"
    table = summary_table([], curves=list(curves.values()))
    assert "| 40000 | 500.5 +- 0.7 (n=2) |" in table


def test_summary_table_lists_mean_std_and_seed_count(tmp_path):
    table = summary_table(_write_results(tmp_path))
    assert "| Hopper-v5 | DAC | SAC |" in table and "| Walker2d-v5 | DAC |" in table
    # Hopper, 10k: DAC seeds 0-2 have mean_return 101, 111, 121 (sample std 10); SAC seeds 0-1 have 101, 111
    # (sample std sqrt(50) = 7.07)
    assert "| 10000 | 111.0 +- 10.0 (n=3) | 106.0 +- 7.1 (n=2) |" in table


def test_bad_csv_raises_clear_error(tmp_path):
    missing = tmp_path / "missing_cols.csv"
    missing.write_text("task,algorithm,seed\nHopper-v5,dac,0\n")
    with pytest.raises(PlotError, match=r"missing_cols.csv: missing column\(s\) env_step, mean_return"):
        plot_learning_curves([missing], tmp_path / "x.png")
    bad = tmp_path / "bad_value.csv"
    bad.write_text("task,algorithm,seed,env_step,mean_return\nHopper-v5,dac,0,10000,12.5\nHopper-v5,dac,zero,1,2\n")
    with pytest.raises(PlotError, match="bad_value.csv: line 3"):
        plot_learning_curves([bad], tmp_path / "x.png")
    empty = tmp_path / "empty.csv"
    empty.write_text("")
    with pytest.raises(PlotError, match="empty.csv: empty file"):
        read_points(empty)
    with pytest.raises(PlotError, match="no such evaluation CSV"):
        read_points(tmp_path / "nope.csv")
    assert not (tmp_path / "x.png").exists()
    assert main([str(missing), "-o", str(tmp_path / "x.png")]) == 2


def test_demo_line_at_table1_or_at_the_given_value(tmp_path, monkeypatch):
    import matplotlib.axes

    lines = []
    real = matplotlib.axes.Axes.axhline

    def spy(self, y=0, *args, **kwargs):
        lines.append((y, kwargs.get("label")))
        return real(self, y, *args, **kwargs)

    monkeypatch.setattr(matplotlib.axes.Axes, "axhline", spy)
    paths = _write_results(tmp_path)
    plot_learning_curves(paths, tmp_path / "a.png")
    assert sorted(lines) == [(2431.0, "demonstrations (Table 1)"), (2648.0, "demonstrations (Table 1)")]
    lines.clear()
    plot_learning_curves(paths, tmp_path / "b.png", demo_values={"Hopper-v5": (2837.8, "demonstrations (bag)")})
    assert sorted(lines) == [(2431.0, "demonstrations (Table 1)"), (2837.8, "demonstrations (bag)")]
    lines.clear()
    plot_learning_curves(paths, tmp_path / "c.png", demo_line=False, demo_values={"Hopper-v5": (1.0, "x")})
    assert lines == []


def test_legends_sit_outside_the_axes_and_the_figure_says_what_line_and_band_are(tmp_path, monkeypatch):
    import matplotlib.figure

    seen = []
    real = matplotlib.figure.Figure.savefig

    def spy(self, *args, **kwargs):
        self.canvas.draw()
        seen.append(
            (
                self._suptitle.get_text() if self._suptitle else "",
                [
                    (ax.get_window_extent(), ax.get_legend().get_window_extent())
                    for ax in self.axes
                    if ax.get_visible() and ax.get_legend() is not None
                ],
            )
        )
        return real(self, *args, **kwargs)

    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", spy)
    plot_learning_curves(_write_results(tmp_path), tmp_path / "c.png", title="T")
    ((title, boxes),) = seen
    assert title.startswith("T\n")
    title = title.replace("\n", " ")  # the caption is wrapped to the figure's width
    assert "mean over the n seeds" in title and "sample std (ddof = 1)" in title
    assert len(boxes) == 2
    for axes_box, legend_box in boxes:
        assert legend_box.y1 <= axes_box.y0  # wholly below the data area
        assert not axes_box.overlaps(legend_box)
