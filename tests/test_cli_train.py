"""dac-train's and dac-study's command lines (issue 36, items 2, 5, 6): dac-train writes into runs/<run_id>/ by
default as dac-launch does, refuses bad demonstrations and unwritable folders in one line before anything is
built, and its help comes from the fields (ranges, the real compile default, no Python constant names);
dac-study --help lists its subcommands and every option's default."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
VENV_BIN = Path(sys.executable).parent


def run(cmd: list[str], cwd: Path, **env: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        cmd, cwd=cwd, capture_output=True, text=True, timeout=300, env=dict(os.environ, DAC_RERUN="none", **env)
    )


def test_dac_train_writes_into_runs_run_id_by_default(tmp_path):
    proc = run(
        [
            str(VENV_BIN / "dac-train"),
            "--task",
            "InvertedPendulum-v5",
            "--algorithm",
            "sac",
            "--steps",
            "300",
            "--eval-interval",
            "0",
            "--eval-episodes",
            "1",
            "--set",
            "warmup_steps=100",
            "hidden=[16,16]",
            "--no-compile",
        ],
        tmp_path,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    (run_dir,) = (tmp_path / "runs").iterdir()
    assert run_dir.name.startswith("InvertedPendulum-v5_sac_s0_")
    assert (run_dir / "results.csv").is_file() and (run_dir / "checkpoints" / "state.json").is_file()
    assert f"dac-train: run {run_dir.name}: output runs/{run_dir.name}" in proc.stderr


CASES = {
    "missing demos": (["--demos", "no/such"], "dac-train: --demos no/such: no such demonstration file or bag"),
    "wrong-task demos": (
        ["--demos", str(ROOT / "bags/walker2d")],
        "demonstrations of 'Walker2d-v5', expected 'Hopper-v5'",
    ),
    "forbidden output": (["--output", "/proc/forbidden"], "dac-train: --output /proc/forbidden: cannot create"),
    "no space for a checkpoint": (
        ["--steps", "1000000000000", "--set", "replay_size=1000000000000"],
        "a checkpoint of this run needs about",
    ),
}


@pytest.mark.parametrize("case", CASES)
def test_dac_train_refuses_bad_input_in_one_line_before_building(case, tmp_path):
    args, expected = CASES[case]
    proc = run([str(VENV_BIN / "dac-train"), *args], tmp_path)
    assert proc.returncode == 2, proc.stderr[-2000:]
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and expected in lines[0] and lines[0].startswith("dac-train: "), proc.stderr
    assert "Traceback" not in proc.stderr


@pytest.mark.parametrize(
    "compile_env, expected", [("1", "compiled for dac, dac_plus, sac"), ("0", "eager for dac, dac_plus, sac")]
)
def test_dac_train_help_shows_the_real_defaults_and_no_python_constants(compile_env, expected, tmp_path):
    proc = run([str(VENV_BIN / "dac-train"), "--help"], tmp_path, DAC_COMPILE=compile_env)
    assert proc.returncode == 0
    text = " ".join(proc.stdout.split())
    assert f"default: the algorithm config's, {expected}" in text, text
    assert "TASKS" not in text and "TEST_TASKS" not in text and "(CONFIGS)" not in text
    assert "one of Hopper-v5, HalfCheetah-v5, Walker2d-v5, Ant-v5, Humanoid-v5, Pendulum-v1" in text
    assert "--steps N, --total-steps N Environment steps of training. (int in [1, inf]; default: 100000)" in text
    assert "default: <output>/results.csv" in text


def test_dac_study_help_lists_subcommands_and_defaults(tmp_path):
    proc = run([str(VENV_BIN / "dac-study"), "--help"], tmp_path)
    assert proc.returncode == 0, proc.stderr
    text = " ".join(proc.stdout.split())
    assert "usage: dac-study [summary | plot] [options]" in text
    assert "dac-study summary the tables" in text and "dac-study plot fig1.png" in text
    for option, default in (
        ("--seeds", "0-4"),
        ("--steps", "200000"),
        ("--out", "benchmarks/results/study"),
        ("--state", "runs/study"),
    ):
        start = text.index(f" {option} ")
        assert f"(default: {default})" in text[start : start + 400], option
    for sub in ("summary", "plot"):
        p = run([str(VENV_BIN / "dac-study"), sub, "--help"], tmp_path)
        assert p.returncode == 0 and "(default: benchmarks/results/study)" in " ".join(p.stdout.split())


SMALL = ["--task", "InvertedPendulum-v5", "--algorithm", "sac", "--eval-episodes", "1", "--no-compile"]
SMALL_SET = ["--set", "warmup_steps=100", "hidden=[16,16]"]


def test_dac_train_seeds_with_a_seed_template_make_each_seeds_folder_and_none_named_by_the_template(tmp_path):
    proc = run(
        [str(VENV_BIN / "dac-train"), *SMALL, "--seeds", "0,1", "--steps", "200", "--eval-interval", "0"]
        + ["--checkpoint-dir", "ck/run_{seed}", *SMALL_SET],
        tmp_path,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert sorted(p.name for p in (tmp_path / "ck").iterdir()) == ["run_0", "run_1"]
    assert all((tmp_path / "ck" / f"run_{s}" / "state.json").is_file() for s in (0, 1))


def test_dac_train_interrupted_says_where_it_resumes_in_one_line_and_exits_130(tmp_path):
    import signal

    cmd = [str(VENV_BIN / "dac-train"), *SMALL, "--steps", "1000000", "--eval-interval", "200", *SMALL_SET]
    proc = subprocess.Popen(
        cmd,
        cwd=tmp_path,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        env=dict(os.environ, DAC_RERUN="none"),
        # Ctrl-C's default action, whatever this process inherited: a job started in the background by a
        # non-interactive shell (nohup ... &) has SIGINT ignored, and its children would ignore it too
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    try:
        assert proc.stderr is not None
        lines = []
        for line in proc.stderr:  # the run is training once its first evaluation is reported
            lines.append(line)
            if "evaluation at step 200" in line:
                break
        else:
            pytest.fail("no evaluation line:\n" + "".join(lines)[-2000:])
        proc.send_signal(signal.SIGINT)
        try:
            _, rest = proc.communicate(timeout=60)
        except subprocess.TimeoutExpired:
            pytest.fail("dac-train still runs 60 s after SIGINT")
        assert proc.returncode == 130, rest[-2000:]
    finally:
        if proc.poll() is None:
            proc.kill()
    assert "Traceback" not in rest, rest[-2000:]
    (run_dir,) = (tmp_path / "runs").iterdir()
    assert (
        f"dac-train: interrupted; evaluation rows so far are in runs/{run_dir.name}/results.csv; the same command "
        f"with --output runs/{run_dir.name} resumes from the last checkpoint in runs/{run_dir.name}/checkpoints" in rest
    ), rest[-2000:]
