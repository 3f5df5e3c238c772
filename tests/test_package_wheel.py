"""The dac_ros distribution as pip builds it (issue 36, item 5): pyproject.toml declares the runtime
dependencies with requirements.txt's pins, and the built wheel installs into a clean venv (no system site
packages, not the checkout) with them and imports every subpackage; its console scripts run there.

The clean venv is made once per dependency list (a full install of torch, ray, mujoco, ... from the machine's
package index, --no-compile: 59 s measured on the 2-core machine; 3 min 6 s with pip's bytecode compile, beside
a training job; 2.3 GB) and kept under ~/.cache/dac_ros/ keyed by that list's hash
($DAC_WHEEL_VENV_CACHE names another folder); later runs reinstall only the freshly built wheel into it (with
--no-deps, then `pip check`), so a dependency added to the code but not to pyproject.toml still fails the
imports here, and a changed dependency list makes a new venv."""

from __future__ import annotations

import hashlib
import os
import re
import shutil
import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
TEST_ONLY = {"pytest", "pytest-xdist", "ruff", "mypy", "rosbags"}
"""requirements.txt entries that only the tests need (pyproject.toml's `test` extra)."""


def requirement_name(spec: str) -> str:
    return re.split(r"[\[=<>!~ ]", spec, maxsplit=1)[0].lower().replace("_", "-")


def requirements() -> list[str]:
    lines = (ROOT / "requirements.txt").read_text().splitlines()
    return [line.strip() for line in lines if line.strip() and not line.startswith("#")]


def project() -> dict:
    return tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]


def test_pyproject_declares_the_runtime_requirements_with_their_pins():
    runtime = [r for r in requirements() if requirement_name(r) not in TEST_ONLY]
    assert project()["dependencies"] == runtime  # same pins, same order: one list to keep up to date
    assert sorted(project()["optional-dependencies"]["test"]) == sorted(
        r for r in requirements() if requirement_name(r) in TEST_ONLY
    )
    assert all("==" in r for r in project()["dependencies"])


def clean_venv_folder() -> Path:
    key = hashlib.sha256("\n".join([sys.version, *project()["dependencies"]]).encode()).hexdigest()[:16]
    base = Path(os.environ.get("DAC_WHEEL_VENV_CACHE") or Path.home() / ".cache" / "dac_ros")
    return base / f"wheel-venv-{key}"


def pip(venv: Path, *args: str, timeout: float = 1500) -> subprocess.CompletedProcess:
    proc = subprocess.run(
        [str(venv / "bin" / "python"), "-m", "pip", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        env={k: v for k, v in os.environ.items() if k != "PYTHONPATH"},
    )
    assert proc.returncode == 0, f"pip {' '.join(args)}:\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}"
    return proc


@pytest.mark.slow
def test_the_wheel_installs_in_a_clean_venv_and_imports_every_subpackage(tmp_path):
    built = subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "wheel",
            "--no-deps",
            "--no-build-isolation",
            "-w",
            str(tmp_path / "dist"),
            str(ROOT),
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert built.returncode == 0, built.stderr[-3000:]
    (wheel,) = (tmp_path / "dist").glob("dac_ros-*.whl")
    with zipfile.ZipFile(wheel) as z:
        packages = sorted(
            n[: -len("/__init__.py")].replace("/", ".") for n in z.namelist() if n.endswith("/__init__.py")
        )
        metadata = z.read(next(n for n in z.namelist() if n.endswith(".dist-info/METADATA"))).decode()
    assert {"dac_ros", "dac_ros.algos", "dac_ros.bags", "dac_ros.ros", "dac_ros.viz"} <= set(packages)
    declared = [line.split(":", 1)[1].strip() for line in metadata.splitlines() if line.startswith("Requires-Dist:")]
    assert [d for d in declared if "extra ==" not in d] == project()["dependencies"]

    venv = clean_venv_folder()
    complete = venv / ".complete"  # written last: a venv cut off while installing is made anew
    if not complete.exists():
        shutil.rmtree(venv, ignore_errors=True)
        venv.parent.mkdir(parents=True, exist_ok=True)
        subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True, timeout=300)
        pip(venv, "install", "--no-compile", "-q", str(wheel))  # the wheel and its declared dependencies
        complete.write_text(wheel.name)
    else:
        pip(venv, "install", "--no-deps", "--force-reinstall", "--no-compile", "-q", str(wheel))
    pip(venv, "check")
    assert "include-system-site-packages = false" in (venv / "pyvenv.cfg").read_text()

    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    env["PATH"] = f"{venv / 'bin'}{os.pathsep}{env.get('PATH', '')}"
    code = (
        "import importlib, sys\n"
        f"for name in {packages!r}:\n"
        "    module = importlib.import_module(name)\n"
        f"    assert module.__file__.startswith({str(venv)!r}), module.__file__\n"
        "print('imported', len(sys.modules))\n"
    )
    imported = subprocess.run(
        [str(venv / "bin" / "python"), "-c", code], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300
    )
    assert imported.returncode == 0, imported.stderr[-3000:]
    info = subprocess.run(
        [str(venv / "bin" / "dac-bag"), "info", str(ROOT / "bags" / "hopper")],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert info.returncode == 0 and "Hopper-v5" in info.stdout, info.stderr[-3000:]
    for script, words in (("dac-train", "--run-id"), ("dac-launch", "'output':"), ("dac-study", "summary")):
        helped = subprocess.run(
            [str(venv / "bin" / script), "--help"], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300
        )
        assert helped.returncode == 0 and words in helped.stdout, (script, helped.stderr[-2000:])
