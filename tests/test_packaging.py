"""The tree as colcon sees it inside a ROS 2 install: four packages (dac_msgs, the dac_ros library as an
ament_python package, the two node packages depending on it). No launch_ros file ships: launch_ros is not
among the PyPI wheels, so one could never run in a test here (docs/ros.md, "Next to a ROS 2 install")."""

from __future__ import annotations

import os
import tomllib
from pathlib import Path

import pytest
from catkin_pkg.package import parse_package

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = {"dac_msgs": "msgs", "dac_ros": "dac_ros_pkg", "learner_node": "learner_node", "sim_node": "sim_node"}
"""Package name -> folder."""


def colcon_discovery(base: Path) -> dict[str, str]:
    """colcon's recursive crawl: a folder with a package.xml is a package and is not descended into; folders
    starting with a dot and those holding COLCON_IGNORE are skipped. Package name -> folder (relative)."""
    found = {}
    for folder, subfolders, files in os.walk(base):
        if "COLCON_IGNORE" in files:
            subfolders[:] = []
            continue
        if "package.xml" in files:
            found[parse_package(Path(folder) / "package.xml").name] = os.path.relpath(folder, base)
            subfolders[:] = []
            continue
        subfolders[:] = sorted(d for d in subfolders if not d.startswith("."))
    return found


def run_setup(folder: str, monkeypatch):
    """The Distribution a package's setup.py describes (what colcon reads), without building anything."""
    from distutils.core import run_setup as distutils_run_setup

    monkeypatch.chdir(ROOT / folder)
    return distutils_run_setup("setup.py", stop_after="init")


def test_colcon_finds_the_four_packages_beside_each_other():
    assert not (ROOT / "package.xml").exists()  # one at the root would hide every package below it
    assert colcon_discovery(ROOT) == PACKAGES


@pytest.mark.parametrize("name", PACKAGES)
def test_package_xml_is_format_3_valid_and_declares_its_dependencies(name):
    pkg = parse_package(ROOT / PACKAGES[name] / "package.xml")
    pkg.validate()  # what colcon and ament check (a maintainer e-mail catkin_pkg rejects fails the build)
    assert (pkg.name, pkg.package_format, pkg.version) == (name, 3, "0.1.0")
    runs = {d.name for d in pkg.exec_depends}
    expected = {
        "dac_msgs": ({"rosidl_default_runtime"}, "ament_cmake"),
        "dac_ros": ({"rclpy", "rcl_interfaces", "dac_msgs"}, "ament_python"),
        "learner_node": ({"dac_ros", "dac_msgs", "rclpy"}, "ament_python"),
        "sim_node": ({"dac_ros", "dac_msgs", "rclpy"}, "ament_python"),
    }[name]
    assert expected[0] <= runs and pkg.get_build_type() == expected[1]


def test_dependency_order_builds_messages_then_the_library_then_the_nodes():
    deps = {
        name: {d.name for d in parse_package(ROOT / folder / "package.xml").exec_depends} & set(PACKAGES)
        for name, folder in PACKAGES.items()
    }
    order, left = [], dict(deps)
    while left:  # topological order, as `colcon list -t` prints it
        ready = sorted(n for n, d in left.items() if d <= set(order))
        assert ready, f"dependency cycle among {sorted(left)}"
        order += ready
        left = {n: d for n, d in left.items() if n not in ready}
    assert order == ["dac_msgs", "dac_ros", "learner_node", "sim_node"]


def test_dac_ros_package_installs_the_library_the_launch_file_and_no_ros2(monkeypatch):
    link = ROOT / "dac_ros_pkg" / "dac_ros"
    assert link.is_symlink() and link.resolve() == (ROOT / "dac_ros").resolve()
    dist = run_setup("dac_ros_pkg", monkeypatch)
    assert (dist.get_name(), dist.get_version()) == ("dac_ros", "0.1.0")
    assert {"dac_ros", "dac_ros.ros", "dac_ros.algos"} <= set(dist.packages)
    installed = {dest: files for dest, files in dist.data_files}
    assert installed == {
        "share/ament_index/resource_index/packages": ["resource/dac_ros"],
        "share/dac_ros": ["package.xml"],
    }
    assert not (ROOT / "dac_ros_pkg" / "launch").exists()  # no launch_ros file: none could run here
    for files in installed.values():
        assert all((ROOT / "dac_ros_pkg" / f).is_file() for f in files)
    scripts = {e.split("=")[0].strip(): e.split("=")[1].strip() for e in dist.entry_points["console_scripts"]}
    venv_scripts = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["scripts"]
    # the venv's ros2 shim stays out of a ROS install, where a real ros2 lives
    assert scripts == {k: v for k, v in venv_scripts.items() if k != "ros2"} and "ros2" in venv_scripts


@pytest.mark.parametrize("folder", ["sim_node", "learner_node"])
def test_node_packages_install_their_marker_and_package_xml(folder, monkeypatch):
    dist = run_setup(folder, monkeypatch)
    assert dict(dist.data_files) == {
        "share/ament_index/resource_index/packages": [f"resource/{folder}"],
        f"share/{folder}": ["package.xml"],
    }
    assert (ROOT / folder / "resource" / folder).is_file()
    assert "install_scripts=$base/lib/" + folder in (ROOT / folder / "setup.cfg").read_text()  # for `ros2 run`
