"""The nodes' command line and the venv's `ros2` shim (issue 36, items 3 and 4): `--help` lists every parameter
with its type, range and default and exits 0 without starting ROS; unknown arguments and `-p` names, bad
values, a missing params file and bad demonstrations are one `[FATAL]` line with exit code 2, before rclpy or a
compile starts; a node still being built honours SIGINT; the shim serves `node list`, `param list/get`,
`interface show`, `topic info/hz` and says in one line what needs a full ROS 2 install."""

from __future__ import annotations

import importlib
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from dac_ros.ros import schema

ROOT = Path(__file__).resolve().parent.parent
VENV_BIN = Path(sys.executable).parent


def run(cmd: list[str], cwd: Path, timeout: float = 120, **env: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        cmd,
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=timeout,
        env=dict(os.environ, DAC_ROS2_SHIM="1", DAC_RERUN="none", **env),
    )


def one_line(proc: subprocess.CompletedProcess, prefix: str, code: int = 2) -> str:
    assert proc.returncode == code, (proc.returncode, proc.stdout[-2000:], proc.stderr[-2000:])
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(prefix), proc.stderr
    assert "Traceback" not in proc.stdout + proc.stderr
    return lines[0]


@pytest.mark.parametrize("node", ["learner_node", "sim_node", "actor_node"])
def test_help_lists_every_parameter_with_range_and_default_and_starts_nothing(node, tmp_path):
    proc = run([str(VENV_BIN / node), "--help"], tmp_path)
    assert proc.returncode == 0 and proc.stderr == "", proc.stderr
    module = {"learner_node": "learner_node.learner", "sim_node": "sim_node.sim", "actor_node": "sim_node.actor"}[node]
    settings = importlib.import_module(module).SETTINGS
    for name, spec in schema.node_specs(settings).items():
        assert f"  {name}: {schema.describe_spec(spec, name)}" in proc.stdout, name
    assert "lr: float in (0.0, 1.0], default 0.0003" in proc.stdout
    assert "TASKS" not in proc.stdout and "CONFIGS" not in proc.stdout
    assert not list(tmp_path.iterdir())  # no runs/.../rerun/*.rrd, no ROS log folder: nothing started


def test_help_shows_the_defaults_of_the_given_algorithm_and_task(tmp_path):
    proc = run(
        [str(VENV_BIN / "learner_node"), "--ros-args", "-p", "algorithm:=gail", "-p", "task:=Ant-v5", "--help"],
        tmp_path,
    )
    assert proc.returncode == 0
    assert "Algorithm gail on Ant-v5" in proc.stdout and "rollout_steps: int in [1, inf], default 5000" in proc.stdout


CASES = {
    "unknown argument": (["--bogus"], "[FATAL] learner_node: unknown argument '--bogus'; a node takes -h/--help"),
    "unknown ROS flag": (["--ros-args", "--frob"], "[FATAL] learner_node: unknown ROS argument '--frob'; known"),
    "unknown -p name": (["--ros-args", "-p", "nosuch:=3"], "[FATAL] parameter nosuch: unknown parameter; known: M,"),
    "bad value": (["--ros-args", "-p", "eval_episodes:=-1"], "[FATAL] parameter eval_episodes: -1 is out of range"),
    "unknown task": (["--ros-args", "-p", "task:=Nope-v1"], "[FATAL] parameter task: unknown task 'Nope-v1'"),
    "missing params file": (
        ["--ros-args", "--params-file", "no_such.yaml"],
        "[FATAL] params file no_such.yaml: no such file",
    ),
    "missing demos": (["--ros-args", "-p", "demos:=no/such"], "[FATAL] parameter demos: no/such: no such"),
    "wrong-task demos": (["--ros-args", "-p", f"demos:={ROOT / 'bags/walker2d'}"], "[FATAL] parameter demos: "),
    "forbidden output": (
        ["--ros-args", "-p", "checkpoint_dir:=/proc/forbidden"],
        "[FATAL] checkpoint_dir /proc/forbidden: cannot create the folder",
    ),
}


@pytest.mark.parametrize("case", CASES)
def test_bad_command_lines_are_one_fatal_line_and_exit_2(case, tmp_path):
    args, expected = CASES[case]
    line = one_line(run([str(VENV_BIN / "learner_node"), *args], tmp_path), "[FATAL] ")
    assert line.startswith(expected), line
    assert not (tmp_path / "runs").exists()  # refused before the node (and its Rerun part) existed


def test_a_params_file_is_read_and_checked_like_the_command_line(tmp_path):
    good = tmp_path / "run.yaml"
    good.write_text("/**:\n  ros__parameters:\n    task: Hopper-v5\n    lr: 0.001\n    hidden: [64, 64]\n")
    assert (
        run([str(VENV_BIN / "learner_node"), "--ros-args", "--params-file", str(good), "--help"], tmp_path).returncode
        == 0
    )
    bad = tmp_path / "bad.yaml"
    bad.write_text("/**:\n  ros__parameters:\n    total_stepz: 5\n")
    line = one_line(run([str(VENV_BIN / "sim_node"), "--ros-args", "--params-file", str(bad)], tmp_path), "[FATAL]")
    assert line.startswith("[FATAL] parameter total_stepz: unknown parameter (did you mean total_steps?)"), line


def test_a_node_being_built_stops_at_sigint(domain_id, tmp_path):
    """SIGINT while the learner compiles its update (compile=true: tens of seconds) stops it at once, exit 0."""
    cmd = [
        str(VENV_BIN / "learner_node"),
        "--ros-args",
        "-p",
        "task:=InvertedPendulum-v5",
        "-p",
        "compile:=true",
        "-p",
        "rerun:=none",
    ]
    proc = subprocess.Popen(
        cmd,
        cwd=tmp_path,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env=dict(os.environ, PYTHONUNBUFFERED="1", RCUTILS_COLORIZED_OUTPUT="0"),
    )
    try:
        for line in proc.stdout:  # the base node is up (its first INFO line); the learner's build follows
            if "dac on InvertedPendulum-v5" in line:
                break
        proc.send_signal(signal.SIGINT)
        rest, _ = proc.communicate(timeout=60)  # not the compile's time: the stop is at once
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, rest
    assert "SIGINT while starting: stopped before the node was up" in rest or "SIGINT: stopping" in rest, rest
    assert "Traceback" not in rest


# ---- the ros2 shim -----------------------------------------------------------------------------------------
def test_shim_interface_show_and_commands_that_need_ros2cli(tmp_path):
    shim = str(VENV_BIN / "ros2")
    proc = run([shim, "interface", "show", "dac_msgs/msg/Status"], tmp_path)
    assert proc.returncode == 0 and "string node" in proc.stdout
    one_line(run([shim, "interface", "show", "dac_msgs/msg/Nope"], tmp_path), "ros2 interface show: no .msg", 1)
    for argv in (["doctor"], ["service", "list"], ["topic", "bw", "/dac/status"], ["param", "set", "/x", "a", "1"]):
        line = one_line(run([shim, *argv], tmp_path), f"ros2 {argv[0]}")
        assert "needs a full ROS 2 install" in line, line


def test_shim_graph_commands_against_a_running_node(domain_id, tmp_path):
    shim = str(VENV_BIN / "ros2")
    actor = subprocess.Popen(
        [
            str(VENV_BIN / "actor_node"),
            "--ros-args",
            "-p",
            "task:=InvertedPendulum-v5",
            "-p",
            "status_period:=0.1",
            "-p",
            "rerun:=none",
        ],
        cwd=tmp_path,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    try:
        got = run([shim, "param", "get", "/actor", "task", "--timeout", "60"], tmp_path)  # waits for the node
        assert got.returncode == 0 and got.stdout.strip() == "task: 'InvertedPendulum-v5'", got.stderr
        listed = run([shim, "param", "list", "actor"], tmp_path)
        assert listed.returncode == 0 and {"task", "lr", "mode", "status_period"} <= set(listed.stdout.split())
        one_line(run([shim, "param", "get", "/actor", "nosuch"], tmp_path), "ros2 param get: /actor has no", 1)
        nodes = run([shim, "node", "list"], tmp_path)
        assert nodes.returncode == 0 and "/actor" in nodes.stdout.split()
        info = run([shim, "topic", "info", "/dac/status"], tmp_path)
        assert info.returncode == 0 and "Type: dac_msgs/msg/Status" in info.stdout
        assert "Publisher count: 1" in info.stdout
        hz = run([shim, "topic", "hz", "/dac/status", "--duration", "3"], tmp_path)
        assert hz.returncode == 0 and "average rate:" in hz.stdout, hz.stdout + hz.stderr
    finally:
        os.killpg(actor.pid, signal.SIGINT)
        actor.wait(30)
