"""A task of the user's own on the robot path over real DDS (docs/robot.md, docs/tasks.md): a robot YAML whose
`task:` is a `module:callable` that is not a MuJoCo environment (tests/user_envs.py's point mass, observation 3,
action 1). The bridge takes only the task's sizes from it; the robot is the stand-in's InvertedPendulum-v5,
three of whose JointState values make the observation and whose slider takes the command. `dac-launch robot:=`
runs the learner, the actor and the bridge on it to a clean end. Every wait is on an event."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest
import yaml
from dac_msgs.msg import Transition

from dac_ros.ros import topics

HERE = Path(__file__).resolve().parent
TASK = "user_envs:point_mass"
STEPS = 200


def robot_yaml(tmp_path: Path) -> Path:
    data = {
        "task": TASK,
        "observation": {
            "sources": [
                {"type": "joint_state", "topic": "/joint_states", "field": "position", "joints": ["slider", "hinge"]},
                {"type": "joint_state", "topic": "/joint_states", "field": "velocity", "joints": ["slider"]},
            ]
        },
        "action": {"controller": "effort_controller", "joints": ["slider"], "lower": [-1.0], "upper": [1.0]},
        "reward": {"topic": "/standin/reward"},
        "episode": {
            "max_steps": 100,
            "termination": "dac_ros.robot.tasks:inverted_pendulum_terminated",
            "reset_service": "/standin/reset",
        },
    }
    path = tmp_path / "robot.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


@pytest.mark.dds
def test_a_user_task_that_is_not_mujoco_runs_through_dac_launch_robot(nodes, probe, tmp_path, monkeypatch):
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join(p for p in (str(HERE), os.environ.get("PYTHONPATH")) if p))
    seen: dict[int, Transition] = {}
    probe.node.create_subscription(
        Transition, topics.TRANSITIONS, lambda m: seen.__setitem__(m.seq, m), topics.TRANSITIONS_QOS
    )
    nodes("standin_robot", {"task": "InvertedPendulum-v5", "rate_hz": 50.0})
    out = tmp_path / "run"
    args = [
        f"robot:={robot_yaml(tmp_path)}",
        "algorithm:=sac",
        f"total_steps:={STEPS}",
        "warmup_steps:=100",
        "eval_episodes:=0",
        "hidden:=[32,32]",
        "batch_size:=32",
        "compile:=false",
        "rerun:=none",
        "progress:=0",
        f"output:={out}",
        "transition_readers:=2",
    ]
    code, text = probe.run(
        [str(Path(sys.executable).parent / "dac-launch"), *args], tmp_path / "launch.log", 180, "the launch to finish"
    )
    assert code == 0, text[-4000:]
    assert "[launch] bridge: exit code 0 (finished); no FATAL/ERROR lines" in text
    assert f"consumed per actor: actor0 {STEPS} (seq 0..{STEPS - 1})" in text
    probe.spin_until(lambda: len(seen) == STEPS, 10, "every transition seen by the probe")
    t = seen[STEPS - 1]
    assert t.task == TASK and len(t.obs) == 3 and len(t.next_obs) == 3 and len(t.action) == 1
    assert all(-1.0 <= seen[k].action[0] <= 1.0 for k in seen)
