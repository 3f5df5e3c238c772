"""The start that says what it is doing (issue 36, item 1): dac-train's progress line names each phase as the run
reaches it (the compile with its cache folder, the demonstrations loaded, the support estimate epoch by epoch
with its loss, the warm-up, training), the support fit tells a listener every epoch, the time left counts the
phases ahead from measured rates, and the learner node reports its phases on /dac/progress. Event order only:
nothing here depends on how long a phase takes."""

from __future__ import annotations

import json
import math
import re

import numpy as np
import pytest
import torch

from dac_ros.algos.common.networks import RNDSupport
from dac_ros.run import cli as train_cli
from dac_ros.run.demos import save_npz
from dac_ros.run.phases import Phases, Timings, left_text, use_compile_cache
from dac_ros.types import Demonstrations
from dac_ros.types import Transition as TransitionData

TASK = "InvertedPendulum-v5"


def demo_file(tmp_path, n: int = 400):
    """Stand-in demonstrations of TASK (random values: the start-up, not the policy, is under test)."""
    rng = np.random.default_rng(0)
    ts = [
        TransitionData(
            i, "expert", i // 100, i % 100, 0, TASK,
            rng.normal(size=4).astype(np.float32), rng.uniform(-3, 3, size=1).astype(np.float32),
            0.0, 1.0, rng.normal(size=4).astype(np.float32), False, i % 100 == 99,
        )
        for i in range(n)
    ]  # fmt: skip
    path = tmp_path / "demos.npz"
    save_npz(path, Demonstrations.from_transitions(ts))
    return path


def test_support_fit_tells_every_epoch_with_its_loss():
    support = RNDSupport(4, (16, 16))
    calls: list[tuple[int, int, float]] = []
    obs = torch.randn(300, 4, generator=torch.Generator().manual_seed(1))
    losses = support.fit(
        obs, 12, 1e-3, 64, torch.Generator().manual_seed(2), window=0, on_epoch=lambda *a: calls.append(a)
    )
    assert [k for k, _, _ in calls] == list(range(1, 13)) and {e for _, e, _ in calls} == {12}
    assert [loss for _, _, loss in calls] == losses and all(math.isfinite(v) for v in losses)
    # the default window stops early: one call per epoch that ran, no more
    calls.clear()
    ran = support.fit(
        obs,
        200,
        1e-3,
        64,
        torch.Generator().manual_seed(2),
        window=2,
        min_gain=0.9,
        on_epoch=lambda *a: calls.append(a),
    )
    assert len(calls) == len(ran) < 200


def test_time_left_counts_the_phases_ahead_from_measured_rates(tmp_path):
    now = [0.0]
    first = Timings("k", tmp_path / "t.json")
    phases = Phases(first, clock=lambda: now[0])
    ahead = [("warmup", 100.0, 1.0), ("training", 1000.0, 1.0)]
    phases.enter("support", 10)
    now[0] = 2.0
    phases.advance(4)  # 0.5 s per epoch, measured here
    assert phases.left(ahead) == (3.0, ["warmup", "training"])  # nothing known of the phases ahead yet
    assert left_text(3.0, ["warmup", "training"]) == "3s+ left (not measured yet: warm-up, training)"
    now[0] = 5.0
    phases.advance(10)
    phases.enter("warmup", 100)
    now[0] = 6.0
    phases.advance(100)  # 0.01 s per step
    phases.enter("training", 1000)
    now[0] = 16.0
    phases.advance(100)  # 0.1 s per step
    phases.finish()
    # a second run of the config: every phase ahead has a rate from the first
    second = Phases(Timings("k", tmp_path / "t.json"), clock=lambda: now[0])
    seconds, unknown = second.left([("support", 10.0, 1.0), *ahead])
    assert unknown == [] and seconds == pytest.approx(10 * 0.5 + 100 * 0.01 + 1000 * 0.1)
    assert left_text(seconds, []) == "~1.8m left" or left_text(seconds, []).startswith("~")
    assert Phases(Timings("other config", tmp_path / "t.json")).left(ahead)[1] == ["warmup", "training"]


def test_compile_cache_is_the_stated_folder_unless_torch_s_variable_is_set(monkeypatch, tmp_path):
    monkeypatch.delenv("TORCHINDUCTOR_CACHE_DIR", raising=False)
    monkeypatch.setenv("DAC_CACHE_DIR", str(tmp_path / "cache"))
    assert use_compile_cache() == str(tmp_path / "cache" / "inductor")
    monkeypatch.setenv("TORCHINDUCTOR_CACHE_DIR", str(tmp_path / "mine"))
    assert use_compile_cache() == str(tmp_path / "mine")


def test_a_run_session_compiles_into_the_stated_folder(monkeypatch, tmp_path):
    """The learner node's and dac-train's RunSession: building the algorithm imports inductor, which would fix
    TORCHINDUCTOR_CACHE_DIR to torch's default (/tmp/torchinductor_<user>) before the session pointed it here."""
    import os

    from dac_ros.config import RunConfig
    from dac_ros.envs import env_spec
    from dac_ros.run.session import RunSession

    monkeypatch.delenv("TORCHINDUCTOR_CACHE_DIR", raising=False)
    monkeypatch.setenv("DAC_CACHE_DIR", str(tmp_path / "cache"))
    session = RunSession(
        RunConfig(task="Hopper-v5", algorithm="dac", total_steps=100, eval_interval=0), env_spec("Hopper-v5")
    )
    assert session.cache == os.environ["TORCHINDUCTOR_CACHE_DIR"] == str(tmp_path / "cache" / "inductor")


PHASE_LINES = [
    ("compile", re.compile(r"^dac-train: compile: the dac update \(cache (\S+)\)")),
    ("demonstrations", re.compile(r"^dac-train: demonstrations: 400 transitions, 4 trajectories loaded from \S+npz")),
    ("support", re.compile(r"^dac-train: support estimate: epoch \d+/6(, loss [0-9.e+-]+)? \|")),
    ("warmup", re.compile(r"^dac-train: warm-up step [\d,]+/300 \|")),
    ("training", re.compile(r"^dac-train: step [\d,]+/300 \|")),
]  # fmt: skip


def test_dac_train_reports_each_phase_in_order(monkeypatch, capsys, tmp_path):
    """A tiny DAC run with compile=true (the compiler itself stubbed out: eager updates, so the test takes
    seconds): the progress line goes through the compile, naming its cache folder, the demonstrations, the
    support estimate's epochs, the warm-up and training, in that order."""
    from dac_ros.algos.common import compiled

    monkeypatch.setattr(compiled, "compile_available", lambda: "stubbed out by the test")
    monkeypatch.setenv("DAC_CACHE_DIR", str(tmp_path / "cache"))
    monkeypatch.delenv("TORCHINDUCTOR_CACHE_DIR", raising=False)
    monkeypatch.chdir(tmp_path)
    threads = torch.get_num_threads()
    try:
        code = train_cli.main(
            [
                "--task", TASK, "--algorithm", "dac", "--demos", str(demo_file(tmp_path)), "--steps", "300",
                "--eval-interval", "0", "--eval-episodes", "1", "--compile", "--threads", "1", "--set",
                "warmup_steps=100", "hidden=[16,16]", "disc_hidden=[16,16]", "rnd_hidden=[16,16]", "rnd_epochs=6",
                "batch_size=32",
            ]
        )  # fmt: skip
    finally:
        torch.set_num_threads(threads)
    err = capsys.readouterr().err
    assert code == 0, err[-3000:]
    lines = err.splitlines()
    first = {}
    for name, pattern in PHASE_LINES:
        hits = [i for i, line in enumerate(lines) if pattern.search(line)]
        assert hits, f"no {name} line in\n{err[-3000:]}"
        first[name] = hits[0]
        if name == "compile":
            assert pattern.search(lines[hits[0]]).group(1) == str(tmp_path / "cache" / "inductor")
    assert list(first.values()) == sorted(first.values()), (first, err[-3000:])
    support = [line for line in lines if "support estimate: epoch" in line]
    assert "epoch 0/6" in support[0] and all(" left" in line for line in support)
    assert "evaluation at step 300" in err
    # what the run measured is kept for the next run's time left
    table = json.loads((tmp_path / "cache" / "timings.json").read_text())
    (entry,) = table.values()
    # the first compile with an empty cache is kept apart (compile_cold): it is no estimate for the cached ones
    assert {"compile_cold", "demonstrations", "support", "warmup", "training"} <= set(entry), entry
    assert "compile" not in entry, entry


@pytest.mark.dds
def test_learner_node_reports_its_phases_on_the_progress_topic(nodes, probe, tmp_path):
    """Over DDS: the learner's /dac/progress goes through the demonstrations loaded, every epoch of the support
    fit (with its loss, while the node's state says it is not yet training), the warm-up and
    training, in that order; the run ends as before."""
    from std_msgs.msg import String
    from test_ros_system import BASE, DAC, Board, start_system, wait_for_exit

    from dac_ros.ros import topics

    reports: list[dict] = []
    probe.node.create_subscription(
        String, topics.PROGRESS, lambda m: reports.append(json.loads(m.data)), topics.PROGRESS_QOS
    )
    params = {
        **BASE,
        **DAC,
        "rnd_epochs": 8,
        "total_steps": 300,
        "warmup_steps": 200,
        "eval_interval": 0,
        "eval_episodes": 1,
        "demos": str(demo_file(tmp_path)),
    }
    board = Board(probe)
    procs = start_system(nodes, params)
    wait_for_exit(probe, board, procs)
    assert all(r["node"] == "learner" for r in reports)
    phases = [r["phase"] for r in reports]
    order = [p for i, p in enumerate(phases) if p and (i == 0 or p != phases[i - 1])]
    assert order == ["demonstrations", "support", "warmup", "training"], order
    loaded = [r for r in reports if r["phase"] == "demonstrations" and r["phase_done"] == 1]
    assert loaded and "400 transitions, 4 trajectories loaded from" in loaded[0]["phase_detail"]
    support = [r for r in reports if r["phase"] == "support"]
    epochs = sorted({int(r["phase_done"]) for r in support if r["phase_done"] > 0})
    assert epochs == list(range(1, 9)), epochs
    # the node is still being built (starting) or, once up, tells the sims it sets up its demonstrations
    assert all(r["phase_total"] == 8 and r["state"] in ("starting", topics.LEARNER_DEMOS_STATE) for r in support)
    for r in support:
        if r["phase_done"] > 0:
            loss = float(re.search(r"loss ([0-9.e+-]+)", r["phase_detail"]).group(1))
            assert math.isfinite(loss), r
    assert reports[-1]["env_step"] == 300 and reports[-1]["state"] == "done", reports[-1]
