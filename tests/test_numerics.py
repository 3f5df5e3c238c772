"""The floating-point mode (dac_ros/numerics.py): denormals flushed to zero in the threads that train and act,
torch's worker threads included; DAC_FLUSH_DENORMAL=0 keeps them. Each check runs in a fresh interpreter (the
mode is per thread and outlives the call that sets it)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

import pytest

PROBE = textwrap.dedent("""
    import json, threading, torch
    torch.set_num_threads(2)
    {setup}
    x = torch.full((4_000_000,), 1e-39)  # denormal; a multiply splits over both intra-op threads
    out = {{"main": (x * 1.0).count_nonzero().item()}}
    def other():  # a thread started afterwards (a Ray runner, an executor) inherits the mode
        out["thread"] = (x * 1.0).count_nonzero().item()
    t = threading.Thread(target=other); t.start(); t.join()
    print(json.dumps(out))
""")

SETUPS = {
    "algorithm": "from dac_ros.algos import ALGORITHMS\nfrom dac_ros.config import config_for\n"
    "from dac_ros.envs import env_spec\n"
    "ALGORITHMS['sac'](env_spec('InvertedPendulum-v5'), config_for('sac', 'InvertedPendulum-v5', "
    "{'hidden': (8,), 'compile': False}), seed=0)",
    "actor": "from dac_ros.run.actor import PolicyActor\nfrom dac_ros.envs import env_spec\n"
    "PolicyActor(env_spec('InvertedPendulum-v5'))",
}


def probe(setup: str, **env: str) -> dict:
    r = subprocess.run(
        [sys.executable, "-c", PROBE.format(setup=setup)],
        capture_output=True,
        text=True,
        timeout=120,
        env={**os.environ, **env},
    )
    assert r.returncode == 0, r.stderr[-2000:]
    return json.loads(r.stdout.strip().splitlines()[-1])


def test_torch_keeps_denormals_without_the_project():
    """The control: a plain interpreter keeps them (else the checks below prove nothing)."""
    assert probe("pass") == {"main": 4_000_000, "thread": 4_000_000}


@pytest.mark.parametrize("where", sorted(SETUPS))
def test_building_an_algorithm_or_an_actor_flushes_denormals_in_every_thread(where):
    assert probe(SETUPS[where]) == {"main": 0, "thread": 0}


def test_the_environment_switch_keeps_denormals():
    assert probe(SETUPS["algorithm"], DAC_FLUSH_DENORMAL="0") == {"main": 4_000_000, "thread": 4_000_000}


def test_a_bad_switch_value_is_named(monkeypatch):
    from dac_ros import numerics

    monkeypatch.setenv("DAC_FLUSH_DENORMAL", "maybe")
    with pytest.raises(ValueError, match="DAC_FLUSH_DENORMAL='maybe': expected 0 or 1"):
        numerics.flush_enabled()


def test_dac_train_runs_in_the_mode_and_short_runs_match_the_ieee_ones(tmp_path):
    """No denormal arises in a short run, so flushing changes nothing there: the same seed gives the same
    evaluation rows with the mode on and off (the mode differs from IEEE arithmetic only below 1.2e-38)."""
    rows = {}
    for flag in ("1", "0"):
        out = tmp_path / f"ftz{flag}.csv"
        cmd = [
            sys.executable,
            "-m",
            "dac_ros.run.cli",
            "--task",
            "InvertedPendulum-v5",
            "--algorithm",
            "sac",
            "--steps",
            "600",
            "--eval-interval",
            "300",
            "--eval-episodes",
            "1",
            "--results",
            str(out),
            "--output",
            str(tmp_path / f"run{flag}"),
            "--set",
            "warmup_steps=200",
            "hidden=32",
            "--no-compile",
        ]
        env = {**os.environ, "DAC_FLUSH_DENORMAL": flag}
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=env)
        assert r.returncode == 0, r.stderr[-2000:]
        rows[flag] = [line.split(",")[:-1] for line in out.read_text().splitlines()]  # less the commit
    assert len(rows["1"]) == 3 and rows["1"] == rows["0"]
