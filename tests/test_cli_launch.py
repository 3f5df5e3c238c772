"""dac-launch before and around its nodes (issue 36, items 2, 3, 4): every cheap check made before a lock is
claimed or a node started, each failure one `dac-launch:` line with exit code 2 and no traceback;
`--show-args`; nodes that start with SIGINT ignored get their SIGINT once they catch it (none lands inside
their imports), and the report names the run's first real error, not what the launcher's stop caused."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from dac_ros.ros import launch

ROOT = Path(__file__).resolve().parent.parent
VENV_BIN = Path(sys.executable).parent


def one_line_error(proc: subprocess.CompletedProcess, prefix: str) -> str:
    """The single stderr line of a refused command (asserting exit code 2, nothing else, no traceback)."""
    assert proc.returncode == 2, (proc.returncode, proc.stdout[-2000:], proc.stderr[-2000:])
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(prefix), proc.stderr
    assert "Traceback" not in proc.stdout + proc.stderr
    return lines[0]


def dac_launch(tmp_path: Path, *args: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, **{launch.DOMAIN_LOCKS_ENV: str(tmp_path / "locks")})
    env.pop("ROS_DOMAIN_ID", None)
    return subprocess.run(
        [str(VENV_BIN / "dac-launch"), *args], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120
    )


@pytest.fixture
def truncated_bag(tmp_path) -> Path:
    bag = tmp_path / "truncated"
    shutil.copytree(ROOT / "bags" / "hopper", bag)
    mcap = next(bag.glob("*.mcap"))
    data = mcap.read_bytes()
    mcap.write_bytes(data[: len(data) // 2])
    return bag


def read_only_folder(tmp_path: Path) -> Path:
    """A folder this process cannot write into: chmod 0555 for a user; for root (whom modes do not stop), a
    kernel folder that refuses files."""
    if os.geteuid() != 0:
        folder = tmp_path / "ro"
        folder.mkdir()
        folder.chmod(0o555)
        return folder
    folder = Path("/sys/kernel")
    try:
        (folder / "probe").write_bytes(b"x")
    except OSError:
        return folder
    pytest.skip("no read-only folder found for root on this machine")


CASES = {
    "unknown task": (["task:=Nope-v1"], "parameter task: unknown task 'Nope-v1'; known tasks: Hopper-v5"),
    "unknown parameter": (["nosuch:=3"], "parameter nosuch: unknown parameter; known: M, ack_timeout"),
    "another algorithm's field": (["rollout_steps:=5"], "parameter rollout_steps: not a parameter of algorithm dac"),
    "out of range": (["lr:=5"], "parameter lr: 5.0 is out of range (0.0, 1.0]"),
    "launch argument": (["grace:=soon"], "grace:='soon': expected a number of seconds"),
    "missing demos": (["demos:=no/such/bag"], "demos:=no/such/bag: no such demonstration file or bag"),
    "wrong-task bag": ([f"bag:={ROOT / 'bags/walker2d'}"], "demonstrations of 'Walker2d-v5', expected 'Hopper-v5'"),
    "forbidden output": (["output:=/proc/forbidden"], "output /proc/forbidden: cannot create the folder"),
    "no space for a checkpoint": (
        ["total_steps:=1000000000000", "replay_size:=1000000000000"],
        "a checkpoint of this run needs about",
    ),
}


@pytest.mark.parametrize("case", CASES)
def test_bad_input_is_one_line_and_exit_2_before_any_node_starts(case, tmp_path):
    args, expected = CASES[case]
    t0 = time.monotonic()
    proc = dac_launch(tmp_path, "progress:=0", *args)
    line = one_line_error(proc, "dac-launch: ")
    assert expected in line, line
    assert "started" not in proc.stdout  # no node was started
    assert time.monotonic() - t0 < 60  # a bound for a broken check only (before: 17-44 s, after a compile)


def test_truncated_bag_is_refused_before_any_node_starts(tmp_path, truncated_bag):
    proc = dac_launch(tmp_path, "progress:=0", f"bag:={truncated_bag}")
    line = one_line_error(proc, f"dac-launch: bag:={truncated_bag}")
    assert "started" not in proc.stdout
    assert "truncated" in line or "corrupt" in line, line


def test_read_only_output_folder_is_the_launchers_one_line(tmp_path):
    folder = read_only_folder(tmp_path)
    line = one_line_error(dac_launch(tmp_path, "progress:=0", f"output:={folder}"), "dac-launch: ")
    assert line.startswith(f"dac-launch: output {folder}: not writable"), line


def test_show_args_lists_every_launch_argument(tmp_path):
    for cmd in (
        [str(VENV_BIN / "dac-launch"), "--show-args"],
        [str(VENV_BIN / "ros2"), "launch", "dac_ros", "train", "--show-args"],
    ):
        proc = subprocess.run(
            cmd, capture_output=True, text=True, timeout=60, cwd=tmp_path, env=dict(os.environ, DAC_ROS2_SHIM="1")
        )
        assert proc.returncode == 0, proc.stderr
        for name, (default, _) in launch.LAUNCH_ARG_DOCS.items():
            assert f"'{name}':" in proc.stdout and f"(default: '{default}')" in proc.stdout
        assert not list(tmp_path.iterdir())  # nothing claimed or written


# ---- SIGINT and the first real error, with stand-in nodes ---------------------------------------------------
FAKE = textwrap.dedent("""\
    #!{python}
    # A stand-in node: 'slow' starts as a node that is still importing (SIGINT as inherited) until the release
    # file exists, then catches SIGINT as node_main does and records it; 'fatal' fails at once.
    import os, pathlib, signal, sys, time
    args = sys.argv[1:]
    node = next(a.split(":=", 1)[1] for a in args if a.startswith("__node:="))
    out = pathlib.Path(next(a.split(":=", 1)[1] for a in args if a.startswith("results:="))).parent
    mode = os.environ.get("FAKE_" + node.upper(), "slow")
    if mode == "fatal":
        print(f"[FATAL] [{{node}}]: parameter total_steps: broken", flush=True)
        sys.exit(2)
    handler = signal.getsignal(signal.SIGINT)
    (out / f"{{node}}.importing").write_text(str(handler == signal.SIG_IGN))
    release = pathlib.Path(os.environ["FAKE_RELEASE"])
    while not release.exists():
        time.sleep(0.02)
    got = []
    signal.signal(signal.SIGINT, lambda *a: got.append(1))
    (out / f"{{node}}.ready").write_text("1")
    while not got:
        time.sleep(0.02)
    if mode == "traceback_on_stop":
        print("Traceback (most recent call last):\\nKeyboardInterrupt", flush=True)
    print(f"[INFO] [{{node}}]: SIGINT: stopping", flush=True)
    sys.exit(0)
    """)
LAUNCHER = (
    "import sys; from dac_ros.ros import launch; launch.executable = lambda name: {fake!r}; "
    "launch.timestamp = lambda: '20250101-000000'; sys.exit(launch.main(sys.argv[1:]))"
)


def start_fake_launch(tmp_path: Path, **env: str) -> tuple[subprocess.Popen, Path]:
    fake = tmp_path / "fake_node"
    fake.write_text(FAKE.format(python=sys.executable))
    fake.chmod(0o755)
    out = tmp_path / "run"
    environ = {k: v for k, v in os.environ.items() if k != "ROS_DOMAIN_ID"}
    environ.update({launch.DOMAIN_LOCKS_ENV: str(tmp_path / "locks"), "FAKE_RELEASE": str(tmp_path / "release"), **env})
    proc = subprocess.Popen(
        [
            sys.executable,
            "-c",
            LAUNCHER.format(fake=str(fake)),
            "task:=InvertedPendulum-v5",
            "progress:=0",
            f"output:={out}",
            "nodes:=learner,actor",
        ],
        cwd=tmp_path,
        env=environ,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    return proc, out


def wait_for(paths: list[Path], proc: subprocess.Popen) -> None:
    deadline = time.monotonic() + 120  # a bound for a broken run only; nothing here is timed
    while not all(p.exists() for p in paths):
        if proc.poll() is not None:
            pytest.fail(f"launcher ended early with {proc.returncode}:\n{proc.stdout.read()}")
        assert time.monotonic() < deadline, [p for p in paths if not p.exists()]
        time.sleep(0.02)


def test_a_node_still_importing_gets_its_sigint_once_it_catches_it(tmp_path):
    proc, out = start_fake_launch(tmp_path)
    try:
        wait_for([out / "learner.importing", out / "actor.importing"], proc)
        assert (out / "learner.importing").read_text() == "True"  # started with SIGINT ignored
        proc.send_signal(signal.SIGINT)  # Ctrl-C while both nodes are "importing": nothing lands there
        while "stopping learner, actor: SIGINT received" not in (line := proc.stdout.readline()):
            assert line, "the launcher never began to stop"
        (tmp_path / "release").write_text("1")  # the imports end: each node catches SIGINT, then gets it
        rest, _ = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, rest
    assert "learner stopped with exit code 0 (clean shutdown)" in rest and "escalating" not in rest, rest
    assert "Traceback" not in rest and "first error" not in rest


def test_the_report_names_the_first_real_error_not_the_stops_tracebacks(tmp_path):
    proc, out = start_fake_launch(tmp_path, FAKE_LEARNER="fatal", FAKE_ACTOR="traceback_on_stop")
    try:
        wait_for([out / "actor.importing"], proc)
        (tmp_path / "release").write_text("1")
        text, _ = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 2, text
    assert "[launch] first error: learner: [FATAL] [learner]: parameter total_steps: broken" in text, text
    assert "the first (after it was asked to stop): Traceback" in text, text
