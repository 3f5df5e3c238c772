"""DAC training with launch_ros: the learner, actor and sim nodes of dac_ros, as `dac-launch` starts them, for a
workspace built with colcon inside a ROS 2 Jazzy install.

    ros2 launch dac_ros train.launch.py task:=Hopper-v5 demos:=/path/to/dac_ros/bags/hopper seed:=1

Every node gets the same parameters (one RunConfig, as with `dac-launch`). The launch arguments below are the
main ones; an empty value leaves the parameter to the node's default (or to params_file:=, a ROS 2
parameters YAML for every node, which carries the others). As `dac-launch` does, results.csv and
checkpoints/ go to output:= (default runs/<run_id>). demos:= names a bag folder or .npz the learner reads;
left empty, the learner waits for a stream on /dac/demonstrations (`ros2 bag play BAG` beside this launch).
The run ends when the learner exits: it finishes last (every transition and the final evaluation consumed).
What `dac-launch` adds and this file does not: its own ROS_DOMAIN_ID per run, the bag player, the stacks of
a node that outlives its grace time.
"""

import time
from pathlib import Path

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction, Shutdown
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

ARGUMENTS = {
    "task": "MuJoCo task, e.g. Hopper-v5 (Table 1's values are its defaults); '': Hopper-v5",
    "algorithm": "dac | sac | gail | pofd | pofd_bc | ddpgfd; '': dac",
    "seed": "seed of the run; '': 0",
    "total_steps": "environment steps; '': the node default",
    "mode": "lockstep | free (a real robot); '': lockstep",
    "demos": "demonstrations the learner reads (a bag folder or .npz); '': streamed on /dac/demonstrations",
    "rerun": "Rerun sink: rrd | serve | viewer | connect | none; '': $DAC_RERUN, else rrd",
    "run_id": "id of the run; '': <task>_<algorithm>_s<seed>_<date>-<time>",
    "output": "folder of results.csv and checkpoints/; '': runs/<run_id>",
    "params_file": "a ROS 2 parameters YAML for every node (any other parameter); '': none",
}
"""Launch argument -> description. All default to '' (not set)."""
INTEGERS = ("seed", "total_steps")
NODES = (("learner", "learner_node", "learner_node"), ("actor", "sim_node", "actor_node"),
         ("sim", "sim_node", "sim_node"))
"""(node name, package, executable), in the start order of `dac-launch` (the learner publishes the first policy)."""


def nodes(context):
    given = {name: LaunchConfiguration(name).perform(context) for name in ARGUMENTS}
    params = {name: int(value) if name in INTEGERS else value for name, value in given.items()
              if value and name not in ("run_id", "output", "params_file")}
    run_id = given["run_id"] or (f"{given['task'] or 'Hopper-v5'}_{given['algorithm'] or 'dac'}_"
                                 f"s{given['seed'] or '0'}_{time.strftime('%Y%m%d-%H%M%S')}")
    output = Path(given["output"] or Path("runs") / run_id)
    params.update(run_id=run_id, results=str(output / "results.csv"), checkpoint_dir=str(output / "checkpoints"))
    if output.name == run_id:  # Rerun part files into <output>/rerun, as dac-launch does
        params["rerun_dir"] = str(output.parent)
    parameters = ([given["params_file"]] if given["params_file"] else []) + [params]
    return [Node(package=package, executable=executable, name=name, parameters=parameters, output="screen",
                 on_exit=Shutdown(reason=f"{name} exited") if name == "learner" else None)
            for name, package, executable in NODES]


def generate_launch_description():
    return LaunchDescription([*(DeclareLaunchArgument(name, default_value="", description=text)
                                for name, text in ARGUMENTS.items()),
                              OpaqueFunction(function=nodes)])
