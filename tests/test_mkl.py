"""DAC_MKL_DISPATCH (dac_ros/mkl.py): MKL's kernels by instruction set (isa), as shipped (vendor), or isa on an AMD
CPU with AVX-512 and vendor elsewhere (auto, the default). The switch acts on the whole process at its first GEMM,
so every case that turns it on runs in a fresh interpreter."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
import torch

from dac_ros import mkl

ROOT = Path(__file__).resolve().parents[1]


def run_python(code: str, dispatch: str | None, tmp: Path | None = None) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k != mkl.ENV}
    if dispatch is not None:
        env[mkl.ENV] = dispatch
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    return subprocess.run(
        [sys.executable, "-c", textwrap.dedent(code)],
        env=env,
        capture_output=True,
        text=True,
        timeout=240,
        cwd=tmp or ROOT,
    )


PRODUCT = """
    import ctypes, json, sys
    import dac_ros
    from dac_ros import mkl
    import torch
    torch.manual_seed(0)
    a, b = torch.randn(96, 256), torch.randn(256, 80)
    y = torch.addmm(torch.randn(80), a, b)
    torch.save(y, sys.argv[-1] if len(sys.argv) > 1 else "y.pt")
    slot = mkl._state.get("slot")
    print(json.dumps({
        "mode": mkl.mode(),
        "calls": mkl.calls(),
        "patched": slot is not None and ctypes.c_uint64.from_address(slot).value != mkl._state["original"],
    }))
"""


def test_isa_points_mkl_at_the_stub_and_agrees_with_vendor_to_rounding_and_repeats_itself(tmp_path):
    results = {}
    for name, dispatch in (("vendor", "vendor"), ("isa", "isa"), ("isa2", "isa")):
        d = tmp_path / name
        d.mkdir()
        p = run_python(PRODUCT, dispatch, d)
        assert p.returncode == 0, p.stderr
        results[name] = (json.loads(p.stdout.strip().splitlines()[-1]), torch.load(d / "y.pt"))
    assert results["vendor"][0] == {"mode": "vendor", "calls": 0, "patched": False}
    for name in ("isa", "isa2"):
        info = results[name][0]
        assert info["mode"] == "isa" and info["patched"] and (info["calls"] >= 1 or mkl.intel_cpu()), info
    torch.testing.assert_close(results["isa"][1], results["vendor"][1], rtol=1e-5, atol=1e-4)
    assert torch.equal(results["isa"][1], results["isa2"][1])  # within the mode: bit for bit


def test_isa_after_a_gemm_is_refused_naming_the_variable_and_the_slot_is_restored():
    code = """
        import ctypes, os, json
        import torch
        a = torch.ones(8, 8)
        torch.mm(a, a)  # MKL chooses its kernels here, as shipped
        os.environ["DAC_MKL_DISPATCH"] = "isa"
        try:
            import dac_ros
        except RuntimeError as e:
            os.environ["DAC_MKL_DISPATCH"] = "vendor"  # the failed import left no dac_ros behind: import it afresh
            from dac_ros import mkl
            path, bias = mkl._loaded(mkl.LIBRARY)
            slot = bias + mkl.plt_slot(path, mkl.SYMBOL)
            real = ctypes.cast(getattr(ctypes.CDLL(path), mkl.SYMBOL), ctypes.c_void_p).value  # MKL's own
            restored = ctypes.c_uint64.from_address(slot).value == real
            print(json.dumps({"error": str(e), "mode": mkl.mode(), "restored": restored}))
        else:
            print(json.dumps({"error": None}))
    """
    p = run_python(code, None)
    assert p.returncode == 0, p.stderr
    out = json.loads(p.stdout.strip().splitlines()[-1])
    if mkl.intel_cpu():  # MKL picks by instruction set there as shipped: isa holds without an error
        assert out["error"] is None
        return
    assert out["error"] and "DAC_MKL_DISPATCH=isa" in out["error"] and "before dac_ros was imported" in out["error"]
    assert out["mode"] == "vendor" and out["restored"]


def test_an_unknown_value_is_refused_at_import_naming_the_variable_and_the_choices():
    p = run_python("import dac_ros", "fast")
    assert p.returncode != 0
    assert "DAC_MKL_DISPATCH='fast': expected one of auto, vendor, isa" in p.stderr


def test_the_plt_slot_of_mkls_vendor_check_is_found_in_torchs_library_and_a_missing_symbol_is_a_keyerror():
    path, bias = mkl._loaded(mkl.LIBRARY)
    offset = mkl.plt_slot(path, mkl.SYMBOL)
    assert 0 < offset < os.path.getsize(path) * 2 and offset % 8 == 0
    with pytest.raises(KeyError):
        mkl.plt_slot(path, "no_such_symbol_anywhere")
    expected = "isa" if mkl.requested() == "isa" or (mkl.requested() == "auto" and mkl.auto_isa_cpu()) else "vendor"
    assert mkl.mode() == expected  # the suite's own process
    assert (mkl.calls() > 0 or mkl.intel_cpu()) if expected == "isa" else mkl.calls() == 0


AUTO = """
    import json, sys
    import dac_ros
    from dac_ros import mkl
    before = {"torch": "torch" in sys.modules, "mode": mkl.mode()}
    import torch
    a = torch.ones(4, 4)
    torch.mm(a, a)
    print(json.dumps({"before": before, "mode": mkl.mode(), "calls": mkl.calls(), "fallback": mkl.fallback(),
                      "auto_isa_cpu": mkl.auto_isa_cpu()}))
"""


def test_auto_is_the_default_and_picks_isa_after_torchs_import_on_an_amd_cpu_with_avx512_only():
    """`import dac_ros` does not import torch; torch's import then brings isa where auto_isa_cpu() (checked here
    against /proc/cpuinfo), and vendor elsewhere, with no fallback either way."""
    with open("/proc/cpuinfo") as f:
        text = f.read()
    flags = set(next(ln for ln in text.splitlines() if ln.startswith("flags")).split(":", 1)[1].split())
    amd512 = "AuthenticAMD" in text and {"avx512f", "avx512bw", "avx512dq", "avx512vl"} <= flags
    for dispatch in (None, "auto"):
        p = run_python(AUTO, dispatch)
        assert p.returncode == 0, p.stderr
        out = json.loads(p.stdout.strip().splitlines()[-1])
        assert out["before"] == {"torch": False, "mode": "vendor"} and out["auto_isa_cpu"] == amd512
        assert out["mode"] == ("isa" if amd512 else "vendor") and out["fallback"] == "", out
        assert (out["calls"] > 0) == amd512, out


def test_auto_after_a_gemm_falls_back_to_vendor_without_an_error_and_the_start_up_note_says_why():
    code = """
        import json
        import torch
        a = torch.ones(8, 8)
        torch.mm(a, a)  # MKL chooses its kernels here, as shipped
        import dac_ros
        from dac_ros import mkl
        from dac_ros.machine import mkl_hint
        print(json.dumps({"mode": mkl.mode(), "fallback": mkl.fallback(), "note": mkl_hint("fp32"),
                          "bf16": mkl_hint("bf16"), "auto_isa_cpu": mkl.auto_isa_cpu()}))
    """
    p = run_python(code, None)
    assert p.returncode == 0, p.stderr
    out = json.loads(p.stdout.strip().splitlines()[-1])
    assert out["mode"] == "vendor" and out["bf16"] is None
    if not out["auto_isa_cpu"]:  # auto picks vendor here: nothing to fall back from
        assert out["fallback"] == "" and out["note"] is None
        return
    assert "before dac_ros was imported" in out["fallback"] and out["fallback"].startswith("DAC_MKL_DISPATCH=auto")
    assert out["note"].startswith("note: MKL runs its AVX2 kernels") and out["fallback"] in out["note"]


def test_rows_and_machine_records_name_the_dispatch():
    code = """
        import json
        import dac_ros
        from dac_ros.machine import machine_record
        from dac_ros.run.evaluation import machine_label
        print(json.dumps({"record": machine_record()["mkl_dispatch"], "label": machine_label()}))
    """
    for dispatch, record in (("vendor", "vendor"), ("isa", "isa")):
        p = run_python(code, dispatch)
        assert p.returncode == 0, p.stderr
        out = json.loads(p.stdout.strip().splitlines()[-1])
        assert out["record"] == record
        assert out["label"].endswith(" | MKL isa") == (record == "isa"), out["label"]


UPDATES = """
    import hashlib, json
    import dac_ros
    import numpy as np
    from dac_ros.algos import ALGORITHMS
    from dac_ros.config import config_for
    from dac_ros.envs import env_spec
    from dac_ros.types import Transition
    task = "Pendulum-v1"
    spec = env_spec(task)
    obs_dim, act_dim, low, high = spec.dims()
    cfg = config_for("sac", task, {"hidden": (64, 64), "batch_size": 64, "compile": False, "device": "cpu"})
    algo = ALGORITHMS["sac"](spec, cfg, seed=3)
    rng = np.random.default_rng(0)
    for i in range(300):
        algo.observe(Transition(
            i, "test", i // 100, i % 100, 1, task, rng.normal(size=obs_dim).astype(np.float32),
            rng.uniform(low, high).astype(np.float32), 1.0, 1.0, rng.normal(size=obs_dim).astype(np.float32),
            False, i % 100 == 99,
        ))
    for _ in range(20):
        algo.update()
    h = hashlib.sha256()
    for m in algo.modules().values():
        for t in m.state_dict().values():
            h.update(t.detach().contiguous().numpy().tobytes())
    print(json.dumps({"hash": h.hexdigest()}))
"""


def test_sac_updates_under_isa_repeat_bit_for_bit_across_processes():
    hashes = []
    for _ in range(2):
        p = run_python(UPDATES, "isa")
        assert p.returncode == 0, p.stderr
        hashes.append(json.loads(p.stdout.strip().splitlines()[-1])["hash"])
    assert hashes[0] == hashes[1]


def test_a_study_forwards_the_dispatch_to_its_trial_workers(monkeypatch):
    from dac_ros.experiments.driver import worker_env

    monkeypatch.setenv(mkl.ENV, "isa")  # read by the workers at their import of dac_ros, not here
    env = worker_env(2)
    assert env[mkl.ENV] == "isa" and env["OMP_NUM_THREADS"] == env["MKL_NUM_THREADS"] == "2"
    monkeypatch.delenv(mkl.ENV)
    assert mkl.ENV not in worker_env(1)


def test_the_start_up_note_appears_only_for_float32_where_auto_fell_back(monkeypatch):
    from dac_ros import machine

    monkeypatch.delenv(mkl.ENV, raising=False)
    monkeypatch.setitem(mkl._state, "fallback", "DAC_MKL_DISPATCH=auto: some reason")
    note = machine.mkl_hint("fp32")
    assert note is not None and "some reason" in note and f"{mkl.ENV}=auto could not switch" in note
    assert machine.mkl_hint("bf16") is None  # bf16's GEMMs are oneDNN's
    monkeypatch.setenv(mkl.ENV, "vendor")  # asked for as shipped: no note
    assert machine.mkl_hint("fp32") is None
    monkeypatch.delenv(mkl.ENV)
    monkeypatch.delitem(mkl._state, "fallback")  # auto did what it set out to (isa, or vendor where it picks that)
    assert machine.mkl_hint("fp32") is None
