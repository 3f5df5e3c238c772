"""`dac-bag import` (dac_ros/robot/importer.py): a bag of the stand-in robot's standard topics, driven by an expert
controller, becomes demonstrations aligned at the bridge's rate, with what was dropped and why. The bag is written
here as `ros2 bag record` would have logged the stand-in's topics: the robot's JointState and reward at each of its
ticks, the expert's command a few ms later, a gap in the JointState, a fall and a reset, an e-stop."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import yaml

from dac_ros.bags import BagWriter, read_demonstrations, read_transitions
from dac_ros.robot import load_config
from dac_ros.robot.importer import import_robot_bag

ROOT = Path(__file__).resolve().parent.parent
CONFIG = ROOT / "dac_ros" / "robot" / "configs" / "standin_inverted_pendulum.yaml"
T0 = 1_000.0
PERIOD = 0.02
STALE = "stale (observation older than max_age 0.1 s)"
AFTER_END = "after an episode's end, before the robot was up again (its reset)"


def expert(qpos, qvel) -> float:
    """A PD controller that balances InvertedPendulum-v5."""
    return float(np.clip(5.0 * qpos[1] + 0.5 * qvel[0] + 0.5 * qvel[1], -3.0, 3.0))


def stamp(t: float) -> dict:
    ns = int(round(t * 1e9))
    return {"sec": ns // 10**9, "nanosec": ns % 10**9}


def record_standin_bag(path: Path, late_ms=lambda i: 0.0, reward_after_ms: float = 0.0) -> dict:
    """The stand-in on InvertedPendulum-v5 for 200 ticks: expert; no JointState for ticks 60..69; from tick 100 a
    push (+3) until the pole falls, 10 ticks down, a reset; an e-stop over ticks 160..165. `late_ms(i)`: tick i's
    messages go out this late (a loaded robot's timer), the reward and end flag `reward_after_ms` after its
    JointState. Returns what was sent per tick: {tick: (qpos, qvel)}, {tick: command} and {tick: reward}."""
    env = gym.make("InvertedPendulum-v5").unwrapped
    env.reset(seed=4)
    states, commands, rewards = {}, {}, {}
    command = 0.0
    fallen_at = None
    with BagWriter(path) as w:
        w.add_topic("/joint_states", "sensor_msgs/msg/JointState")
        w.add_topic("/effort_controller/commands", "std_msgs/msg/Float64MultiArray")
        w.add_topic("/standin/reward", "std_msgs/msg/Float64")
        w.add_topic("/standin/terminated", "std_msgs/msg/Bool")
        w.add_topic("/estop", "std_msgs/msg/Bool")
        for i in range(200):
            t = T0 + i * PERIOD + late_ms(i) * 1e-3
            if i > 0:
                _, reward, terminated, _, _ = env.step(np.array([command], np.float32))
            else:
                reward, terminated = 0.0, False
            if fallen_at is not None and i == fallen_at + 10:
                env.reset(seed=5)
                terminated, fallen_at = False, -1
            qpos, qvel = env.data.qpos.copy(), env.data.qvel.copy()
            states[i], rewards[i] = (qpos, qvel), float(reward)
            ns = int(round(t * 1e9))
            ns_reward = ns + int(reward_after_ms * 1e6)
            if not 60 <= i < 70:
                w.write_message(
                    "/joint_states",
                    {
                        "header": {"stamp": stamp(t), "frame_id": ""},
                        "name": ["slider", "hinge"],
                        "position": qpos.tolist(),
                        "velocity": qvel.tolist(),
                        "effort": [0.0, 0.0],
                    },
                    ns,
                )
            w.write_message("/standin/reward", {"data": float(reward)}, ns_reward)
            w.write_message("/standin/terminated", {"data": bool(terminated)}, ns_reward)
            if i in (160, 166):
                w.write_message("/estop", {"data": i == 160}, ns + 1_000_000)
            if terminated and fallen_at is None:
                fallen_at = i
            command = 3.0 if 100 <= i and fallen_at is None else expert(qpos, qvel)
            commands[i] = command
            w.write_message(
                "/effort_controller/commands",
                {"layout": {"dim": [], "data_offset": 0}, "data": [command]},
                ns + 4_000_000,
            )
    return {"states": states, "commands": commands, "rewards": rewards}


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    path = tmp_path_factory.mktemp("robot") / "standin_bag"
    return path, record_standin_bag(path)


def test_import_aligns_at_the_bridge_rate_and_reports_what_it_dropped(recorded):
    path, sent = recorded
    cfg = load_config(CONFIG)
    ts, report = import_robot_bag(path, cfg, reward_delay=10)
    assert report.ticks == 200  # from the first JointState at the bridge's 50 Hz to the last message
    # each step: the JointState of its tick, the command logged within it, the next tick's state
    by_obs = {tuple(np.float32(np.concatenate(s))): i for i, s in sent["states"].items()}
    ticks = [by_obs[tuple(t.obs)] for t in ts]
    fresh = [(t, k) for t, k in zip(ts, ticks, strict=True) if k != 59]  # 59: the last JointState before the gap
    assert all(t.action[0] == np.float32(sent["commands"][k]) for t, k in fresh)
    assert all(tuple(t.next_obs) == tuple(np.float32(np.concatenate(sent["states"][k + 1]))) for t, k in fresh)
    gap = [t for t, k in zip(ts, ticks, strict=True) if k == 59]  # its observation, up to max_age old, is used
    assert [t.action[0] for t in gap] == [np.float32(sent["commands"][k]) for k in range(59, 59 + len(gap))]
    assert len(gap) == 4 and gap[-1].truncated  # then the observation is stale: the trajectory is cut
    assert report.held == 0  # every command was logged 4 ms into its step
    d = report.dropped
    assert d[STALE] == 7, d  # the JointState gap: older than 0.1 s at ticks 65..70, and the step into the gap
    assert d["during an e-stop"] == 6 and d["the last tick (no next observation)"] == 1
    assert d[AFTER_END] == 10, d  # the pole lay there until the reset
    ends = [t for t in ts if t.terminated]
    assert len(ends) == 1 and abs(ends[0].next_obs[1]) > 0.2
    # trajectories: steps from 0, each ends terminated or truncated (a cut); rewards delayed per trajectory
    episodes = sorted({t.episode_id for t in ts})
    assert len(episodes) == report.episodes == 4  # cut by the gap, the fall, the e-stop, the bag's end
    for e in episodes:
        traj = [t for t in ts if t.episode_id == e]
        assert [t.step for t in traj] == list(range(len(traj)))
        assert traj[-1].terminated or traj[-1].truncated
        assert not any(t.terminated or t.truncated for t in traj[:-1])
        assert sum(t.reward for t in traj) == pytest.approx(sum(t.true_reward for t in traj))
        assert all(t.reward == 0.0 for t in traj[:-1] if (t.step + 1) % 10)  # paid every 10 steps and at the end
    assert report.transitions == len(ts) == 200 - sum(d.values())
    # each transition stamped with its tick t_k = t_0 + k / rate_hz, on the bag's clock, in order
    ticks = [(t.header.stamp_ns - ts[0].header.stamp_ns) / 20e6 for t in ts]
    assert ts[0].header.stamp_ns >= 10**12 and ticks == [round(k) for k in ticks] and ticks == sorted(set(ticks))
    assert report.stamps == (ts[0].header.stamp_ns * 1e-9, ts[-1].header.stamp_ns * 1e-9)


def test_a_late_jointstate_still_pairs_with_its_own_command_and_reward(tmp_path):
    """A robot whose timer runs late by up to 4 ms on some ticks (a loaded machine), its reward and end flag logged
    1 ms after the JointState (they have no header): each step is still (its own JointState, the command given
    for it, the reward of the step to the next). Ticks on the stamps themselves paired every late JointState's
    predecessor with its command."""
    path = tmp_path / "jittered"
    sent = record_standin_bag(path, late_ms=lambda i: [0.0, 3.0, 1.0, 4.0][i % 4], reward_after_ms=1.0)
    ts, report = import_robot_bag(path, load_config(CONFIG), reward_delay=1)
    by_obs = {tuple(np.float32(np.concatenate(s))): i for i, s in sent["states"].items()}
    ticks = [by_obs[tuple(t.obs)] for t in ts]
    fresh = [(t, k) for t, k in zip(ts, ticks, strict=True) if k != 59 and k + 1 in sent["states"]]
    assert len(fresh) > 150
    assert all(t.action[0] == np.float32(sent["commands"][k]) for t, k in fresh)
    assert all(tuple(t.next_obs) == tuple(np.float32(np.concatenate(sent["states"][k + 1]))) for t, k in fresh)
    assert all(t.true_reward == pytest.approx(sent["rewards"][k + 1]) for t, k in fresh)
    assert report.held == 0


def test_dac_bag_import_cli(recorded, tmp_path):
    path, _ = recorded
    dac_bag = str(Path(sys.executable).parent / "dac-bag")
    out = tmp_path / "demos"
    run = subprocess.run(
        [dac_bag, "import", str(path), "--robot", str(CONFIG), "-o", str(out)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert run.returncode == 0, run.stderr
    lines = run.stdout.splitlines()
    assert lines[0].startswith("import: 200 ticks at the bridge's rate -> ") and "in 4 trajectories" in lines[0]
    assert lines[2].startswith("import: stamps: 1000.") and "s of the bag's clock)" in lines[2]
    assert lines[3].startswith("import: dropped: ") and "during an e-stop" in lines[3]
    assert lines[-1].startswith(f"import: wrote {out} (")
    demos = read_demonstrations(out, task="InvertedPendulum-v5")
    assert [t.header for t in read_transitions(out)][0].stamp_ns // 10**9 == 1000  # the stamps are in the bag
    assert demos.n_trajectories == 4 and demos.obs.shape[1] == 4 and demos.actions.shape[1] == 1
    assert len(read_transitions(out)) == len(demos)

    bad = tmp_path / "bad.yaml"
    data = yaml.safe_load(CONFIG.read_text())
    data["episode"]["max_step"] = 5
    bad.write_text(yaml.safe_dump(data))
    run = subprocess.run(
        [dac_bag, "import", str(path), "--robot", str(bad), "-o", str(tmp_path / "x")],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert run.returncode == 2 and run.stderr.strip().splitlines() == [
        f"dac-bag: error: robot config {bad}: episode.max_step: unknown field (known here: end_topic, max_steps, "
        "reset_service, reset_timeout, termination)"
    ]

    data = yaml.safe_load(CONFIG.read_text())
    data["reward"]["topic"] = "/robot/reward"
    other = tmp_path / "other.yaml"
    other.write_text(yaml.safe_dump(data))
    run = subprocess.run(
        [dac_bag, "import", str(path), "--robot", str(other), "-o", str(tmp_path / "y")],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert run.returncode == 1 and run.stderr.strip().splitlines() == [
        f"dac-bag: error: {path}: no topic /robot/reward (the robot config reads std_msgs/msg/Float64 there; the bag "
        "has /effort_controller/commands, /estop, /joint_states, /standin/reward, /standin/terminated)"
    ]
    assert not (tmp_path / "x").exists() and not (tmp_path / "y").exists()
