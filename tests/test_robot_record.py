"""Demonstrations recorded live over DDS from the stand-in robot (docs/robot.md, "Demonstrations from a robot"): an
expert drives the stand-in's InvertedPendulum-v5 through its standard topics (a PD controller answering each
JointState with a Float64MultiArray command), `dac-bag record` records them, `dac-bag import` turns the bag into a
demonstration bag with the robot's stamps (the reward from the YAML's reward function), and DAC trains a few hundred
steps on it (`dac-train --demos`). Every wait is on an event (a process's exit, a message count)."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from dac_ros.bags import bag_info, read_demonstrations, read_transitions

ROOT = Path(__file__).resolve().parent.parent
STANDIN_IP = ROOT / "dac_ros" / "robot" / "configs" / "standin_inverted_pendulum.yaml"
BIN = Path(sys.executable).parent
TOPICS = ["/joint_states", "/effort_controller/commands"]
TICKS = 160
"""Stand-in ticks to record (2 messages a tick: the JointState, the expert's command)."""
MAX_STEPS = 40


def expert_command(names, position, velocity) -> float:
    """A PD controller that balances InvertedPendulum-v5 (the slider's and the hinge's state by joint name)."""
    q = dict(zip(names, position, strict=True))
    v = dict(zip(names, velocity, strict=True))
    return float(np.clip(5.0 * q["hinge"] + 0.5 * v["slider"] + 0.5 * v["hinge"], -3.0, 3.0))


@pytest.mark.dds
def test_a_bag_recorded_live_from_the_standin_imports_and_trains_dac(nodes, probe, tmp_path):
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray
    from std_srvs.srv import Trigger

    robot = nodes("standin_robot", {"task": "InvertedPendulum-v5", "rate_hz": 50.0, "seed": 3})
    commands = probe.node.create_publisher(Float64MultiArray, TOPICS[1], 10)
    seen = {"states": 0}

    def on_state(msg) -> None:  # the expert: a command for every JointState, at once
        seen["states"] += 1
        commands.publish(Float64MultiArray(data=[expert_command(msg.name, msg.position, msg.velocity)]))

    probe.node.create_subscription(JointState, TOPICS[0], on_state, 10)
    probe.spin_until(lambda: seen["states"] >= 5, 60, "the stand-in's JointState", robot.log)
    reset = probe.node.create_client(Trigger, "/standin/reset")  # up from where it fell before the expert came
    probe.spin_until(reset.service_is_ready, 30, "the stand-in's reset service", robot.log)
    answer = reset.call_async(Trigger.Request())
    probe.spin_until(answer.done, 30, "the reset", robot.log)
    assert answer.result().success

    bag, rec_log = tmp_path / "teleop", tmp_path / "record.log"
    started = time.time()
    with open(rec_log, "w") as f:
        rec = subprocess.Popen(
            [str(BIN / "dac-bag"), "record", "-o", str(bag), *TOPICS, "--max-messages", str(2 * TICKS)],
            stdout=f,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
        assert probe.wait_exit(rec, 120, "dac-bag record to take its messages", rec_log) == 0, rec_log.read_text()
    ended = time.time()
    counts = {t["name"]: t["count"] for t in bag_info(bag)["topics"]}
    assert set(counts) == set(TOPICS) and sum(counts.values()) == 2 * TICKS, counts

    cfg = yaml.safe_load(STANDIN_IP.read_text())
    cfg["episode"]["max_steps"] = MAX_STEPS
    cfg["reward"] = {"function": "dac_ros.robot.tasks:inverted_pendulum_reward"}  # of the observation: exact
    robot_yaml = tmp_path / "robot.yaml"
    robot_yaml.write_text(yaml.safe_dump(cfg))
    demos = tmp_path / "demos"
    run = subprocess.run(
        [str(BIN / "dac-bag"), "import", str(bag), "--robot", str(robot_yaml), "-o", str(demos)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert run.returncode == 0, run.stdout + run.stderr
    assert "import: stamps: " in run.stdout and f"import: wrote {demos} (" in run.stdout
    ts = read_transitions(demos)
    d = read_demonstrations(demos, task="InvertedPendulum-v5")
    assert d.n_trajectories >= 2 and len(d) >= 2 * MAX_STEPS
    lengths = np.bincount(d.episode_ids)
    assert [d.returns[e] for e in range(len(lengths))] == lengths.tolist()  # the expert holds the pole: 1 a step
    assert sorted(lengths)[-2:] == [MAX_STEPS, MAX_STEPS]  # ended by the time limit (the last may be cut)
    stamps = np.array([t.header.stamp_ns for t in ts]) * 1e-9  # the robot's JointState stamps: its ROS clock
    assert started - 5 < stamps[0] and stamps[-1] < ended and np.all(np.diff(stamps) > 0)
    ticks = np.diff([t.header.stamp_ns for t in ts]) / 20e6  # on the ticks of the bridge's rate (to float's ulp)
    assert np.allclose(ticks, np.round(ticks), atol=1e-4) and np.round(ticks).min() >= 1

    out, log = tmp_path / "run", tmp_path / "train.log"
    with open(log, "w") as f:
        train = subprocess.Popen(
            [
                str(BIN / "dac-train"),
                "--task",
                "InvertedPendulum-v5",
                "--algorithm",
                "dac",
                "--demos",
                str(demos),
                "--steps",
                "300",
                "--eval-interval",
                "300",
                "--eval-episodes",
                "1",
                "--threads",
                "1",
                "--no-compile",
                "--output",
                str(out),
                "--set",
                "warmup_steps=100",
                "hidden=[32,32]",
                "batch_size=32",
            ],
            stdout=f,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
        assert probe.wait_exit(train, 300, "dac-train on the imported demonstrations", log) == 0, log.read_text()
    rows = (out / "results.csv").read_text().splitlines()
    header = rows[0].split(",")
    last = dict(zip(header, rows[-1].split(","), strict=True))
    assert last["algorithm"] == "dac" and int(last["env_step"]) == 300 and np.isfinite(float(last["mean_return"]))
    text = log.read_text()
    loaded = f"dac-train: demonstrations: {len(d)} transitions, {d.n_trajectories} trajectories loaded from {demos}"
    assert loaded in text and f"demonstrations set from {demos}: {len(d)} transitions" in text
