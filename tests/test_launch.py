"""The launcher's arguments and the venv's `ros2` shim: its own commands, and handing every command to a
real ROS 2 `ros2` (on PATH, or under /opt/ros/<distro>) so that an installed ROS 2 is never shadowed."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from dac_ros.ros import cli, launch

VENV_BIN = Path(sys.executable).parent
SHIM = VENV_BIN / "ros2"
FAKE_ROS2 = """#!/bin/sh
# a stand-in for ros2cli: records what it was asked, one argument a line, and who sourced it
{{ echo "sourced=${{FAKE_SOURCED:-}}"; for a in "$@"; do printf '%s\\n' "$a"; done; }} > "{record}"
exit 7
"""
COMMANDS = [
    ["run", "sim_node", "sim_node", "--ros-args", "-p", "task:=Hopper-v5"],
    ["launch", "dac_ros", "train.launch.py", "task:=Hopper-v5"],
    ["bag", "info", "bags/hopper"],
    ["topic", "echo", "/dac/status", "--once"],
    ["pkg", "executables"],
    ["doctor", "--report"],  # a command the shim does not have
]


def test_launcher_arguments():
    assert launch.parse_args(["task:=Ant-v5", "bag:=bags/ant", "hidden:=[64,64]"]) == (
        {"bag": "bags/ant"},
        {"task": "Ant-v5", "hidden": "[64,64]"},
    )
    with pytest.raises(ValueError, match="expected name:=value"):
        launch.parse_args(["task=Ant-v5"])
    with pytest.raises(ValueError, match="not both"):
        launch.Launcher(["bag:=x", "demos:=y.npz"])
    assert 1 <= launch.default_domain("some-run") <= 100
    assert launch.describe_exit(-9) == "exit code -9 (killed by SIGKILL)"
    assert launch.describe_exit(0, stopped=True) == "exit code 0 (clean shutdown)"


def test_launcher_passes_parameters_run_id_and_outputs(tmp_path):
    launcher = launch.Launcher(
        ["task:=Walker2d-v5", "seed:=4", f"output:={tmp_path}", "run_id:=r1", "domain_id:=42", "bag:=bags/walker"]
    )
    names = [c.name for c in launcher.children]
    assert names == ["learner", "actor", "sim", "bag_player"] and launcher.domain == 42
    cmd = launcher.children[0].cmd
    for p in (
        "task:=Walker2d-v5",
        "seed:=4",
        "run_id:=r1",
        f"results:={tmp_path / 'results.csv'}",
        f"checkpoint_dir:={tmp_path / 'checkpoints'}",
    ):
        assert p in cmd
    player = launcher.children[3].cmd
    assert Path(player[0]).name == "dac-bag" and player[1:3] == ["play", "bags/walker"]  # not ros2: see launch.py


def test_ros2_shim_usage_errors(capsys, monkeypatch):
    monkeypatch.setenv(cli.FORCE_SHIM, "1")  # the shim's own commands, whatever this machine has installed
    assert cli.main(["run", "sim_node", "no_such_exe"]) == 2
    assert "has: actor_node, robot_bridge, sim_node, standin_robot" in capsys.readouterr().err
    assert cli.main(["launch", "dac_ros", "nope"]) == 2
    assert cli.main(["pkg", "executables", "learner_node"]) == 0
    assert "learner_node learner_node" in capsys.readouterr().out
    assert cli.main(["bag", "info", "/nonexistent/bag"]) != 0  # dispatched to dac_ros.ros.bag_cli
    assert "/nonexistent/bag" in capsys.readouterr().err


def fake_ros2(folder: Path, record: Path) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    exe = folder / "ros2"
    exe.write_text(FAKE_ROS2.format(record=record))
    exe.chmod(0o755)
    return exe


def recorded(record: Path) -> tuple[str, list[str]]:
    """(what sourced the fake, the arguments it got)."""
    lines = record.read_text().splitlines()
    return lines[0].removeprefix("sourced="), lines[1:]


def shim_env(search_path: str) -> dict[str, str]:
    env = dict(os.environ, PATH=search_path)
    env.pop(cli.FORCE_SHIM, None)
    return env


@pytest.mark.parametrize("argv", COMMANDS, ids=[c[0] for c in COMMANDS])
def test_shim_hands_every_command_to_a_real_ros2_later_on_path(argv, tmp_path):
    record = tmp_path / "argv.txt"
    fake_ros2(tmp_path / "ros" / "bin", record)
    search_path = os.pathsep.join([str(VENV_BIN), str(tmp_path / "ros" / "bin"), "/usr/bin", "/bin"])
    p = subprocess.run([str(SHIM), *argv], env=shim_env(search_path), capture_output=True, text=True, timeout=120)
    assert p.returncode == 7, p.stderr  # the fake's exit code: the shim became it (exec)
    assert recorded(record) == ("", argv)


def test_shim_sources_and_runs_an_unsourced_ros_install_jazzy_first(tmp_path):
    """No ros2 on PATH, two distros under the ROS root: jazzy's setup.bash is sourced (with no positional
    arguments of ours), then its ros2 gets the command."""
    record, root = tmp_path / "argv.txt", tmp_path / "opt_ros"
    for distro in ("humble", "jazzy"):
        fake_ros2(root / distro / "bin", record)
        (root / distro / "setup.bash").write_text(f'export FAKE_SOURCED="{distro} with $# argument(s)"\n')
    code = (
        f"import sys; from pathlib import Path; from dac_ros.ros import cli; cli.ROS_ROOT = Path({str(root)!r}); "
        "sys.exit(cli.main(sys.argv[1:]))"
    )
    argv = ["topic", "list", "-t"]
    p = subprocess.run(
        [sys.executable, "-c", code, *argv],
        env=shim_env(os.pathsep.join(["/usr/bin", "/bin"])),
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert p.returncode == 7, p.stderr
    assert recorded(record) == ("jazzy with 0 argument(s)", argv)


def test_shim_runs_its_own_commands_without_a_real_ros2(tmp_path, monkeypatch, capsys):
    """Only shims on PATH (this venv's and another project venv's), nothing under the ROS root: no hand-over."""
    other_venv = tmp_path / "other_venv" / "bin"
    other_venv.mkdir(parents=True)
    (other_venv / "ros2").write_text(SHIM.read_text())  # a console script of dac_ros.ros.cli
    (other_venv / "ros2").chmod(0o755)
    monkeypatch.setattr(cli, "ROS_ROOT", tmp_path / "no_ros")
    monkeypatch.setenv("PATH", os.pathsep.join([str(VENV_BIN), str(other_venv)]))
    monkeypatch.delenv(cli.FORCE_SHIM, raising=False)

    def no_exec(*args):
        raise AssertionError(f"handed over to {args}")

    monkeypatch.setattr(os, "execv", no_exec)
    assert cli.real_ros2() is None
    assert cli.main(["pkg", "executables", "sim_node"]) == 0
    assert capsys.readouterr().out.splitlines() == [
        "sim_node actor_node",
        "sim_node robot_bridge",
        "sim_node sim_node",
        "sim_node standin_robot",
    ]


def test_shim_keeps_its_own_commands_when_asked_even_beside_a_real_ros2(tmp_path, monkeypatch, capsys):
    fake_ros2(tmp_path / "ros" / "bin", tmp_path / "argv.txt")
    monkeypatch.setenv("PATH", os.pathsep.join([str(VENV_BIN), str(tmp_path / "ros" / "bin")]))
    assert cli.real_ros2() == [str(tmp_path / "ros" / "bin" / "ros2")]
    monkeypatch.setenv(cli.FORCE_SHIM, "1")
    monkeypatch.setattr(os, "execv", lambda *args: pytest.fail(f"handed over to {args}"))
    assert cli.main(["pkg", "executables", "learner_node"]) == 0
    assert capsys.readouterr().out == "learner_node learner_node\n"
    assert not (tmp_path / "argv.txt").exists()
