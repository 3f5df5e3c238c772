"""The `dac_ros` library as an ament_python package for colcon (the venv installs it from ../pyproject.toml).

colcon stops descending at the first folder it identifies as a package, so a package.xml at the repository
root would hide sim_node, learner_node and msgs: this folder is the package instead, and `dac_ros` here is a
symbolic link to the library at the root. The console scripts are those of ../pyproject.toml except the
`ros2` shim: installed next to a real ROS 2, it must not shadow its ros2 (`ros2 run dac_ros dac-launch`
etc. reach the others).
"""

import tomllib
from pathlib import Path

from setuptools import find_packages, setup

package_name = "dac_ros"
project = tomllib.loads((Path(__file__).resolve().parent.parent / "pyproject.toml").read_text())["project"]

setup(
    name=package_name,
    version=project["version"],
    packages=find_packages(include=[package_name, f"{package_name}.*"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="dac_ros maintainers",
    maintainer_email="maintainers@dac-ros.dev",
    description="Demonstration Actor Critic (DAC) as a ROS 2 node-based learning system: the library",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [f"{name} = {target}" for name, target in project["scripts"].items() if name != "ros2"],
    },
)
