from setuptools import setup

package_name = "sim_node"

setup(
    name=package_name,
    version="0.1.0",
    packages=[package_name],
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="dac_ros maintainers",
    maintainer_email="maintainers@dac-ros.dev",
    description="MuJoCo simulation node (delayed sparse reward) and actor node of dac_ros",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "sim_node = sim_node.sim:main",
            "actor_node = sim_node.actor:main",
            "robot_bridge = sim_node.robot_bridge:main",
            "standin_robot = sim_node.standin_robot:main",
        ],
    },
)
