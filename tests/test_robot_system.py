"""The robot path over real DDS (docs/robot.md): the stand-in robot (standard messages only) -> the robot bridge ->
the learner, the actor's answers -> the robot's controller. Transitions arrive with the task's shapes, rewards
and episode ends; the e-stop and the hold on a late answer work end to end; bad input is one line and exit 2
before anything moves; `dac-launch robot:=` runs the whole path to a clean end. Every wait is on an event."""

from __future__ import annotations

import csv
import os
import re
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from dac_msgs.msg import Status, Transition
from std_msgs.msg import Bool, Float64MultiArray, String

from dac_ros.ros import topics

ROOT = Path(__file__).resolve().parent.parent
STANDIN_IP = ROOT / "dac_ros" / "robot" / "configs" / "standin_inverted_pendulum.yaml"
COMMANDS = "/effort_controller/commands"
RUN = {
    "task": "InvertedPendulum-v5",
    "algorithm": "sac",
    "seed": 1,
    "hidden": [32, 32],
    "batch_size": 32,
    "threads": 1,
    "status_period": 0.2,
    "rerun": "none",
    "mode": "free",
    "warmup_steps": 10_000,
    "eval_episodes": 0,
}
TIMEOUT = 120


def robot_yaml(tmp_path: Path, **changes) -> Path:
    data = yaml.safe_load(STANDIN_IP.read_text())
    for section, values in changes.items():
        if isinstance(values, dict):
            data[section].update(values)
        else:
            data[section] = values
    path = tmp_path / "robot.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


class Watch:
    """What the probe sees: transitions by seq, the commands sent to the robot, every node's Status."""

    def __init__(self, probe):
        self.transitions: dict[int, Transition] = {}
        self.commands: list[float] = []
        self.status: dict[str, Status] = {}
        n = probe.node
        n.create_subscription(
            Transition, topics.TRANSITIONS, lambda m: self.transitions.__setitem__(m.seq, m), topics.TRANSITIONS_QOS
        )
        n.create_subscription(Float64MultiArray, COMMANDS, lambda m: self.commands.append(float(m.data[0])), 10)
        n.create_subscription(
            Status, topics.STATUS, lambda m: self.status.__setitem__(m.node, m), topics.STATUS_SUB_QOS
        )
        self.estop = n.create_publisher(Bool, "/estop", 10)

    def state(self, node: str) -> str:
        return self.status[node].state if node in self.status else ""


@pytest.mark.dds
def test_standin_robot_through_the_bridge_estop_and_hold(nodes, probe, tmp_path):
    cfg = robot_yaml(tmp_path)
    robot = nodes("standin_robot", {"task": "InvertedPendulum-v5", "rate_hz": 50.0})
    run = dict(RUN, total_steps=100_000, run_id="robot1", results=str(tmp_path / "results.csv"))
    learner = nodes("learner_node", run, name="learner")
    actor = nodes("actor_node", run, name="actor")
    bridge = nodes("robot_bridge", dict(run, robot=str(cfg), transition_readers=2), name="bridge")
    w = Watch(probe)
    logs = lambda: "\n".join(f"--- {p.name}\n{p.log()[-2500:]}" for p in (bridge, actor, learner, robot))  # noqa: E731

    probe.spin_until(lambda: len(w.transitions) >= 120, TIMEOUT, "120 transitions through the bridge", logs)
    ts = [w.transitions[s] for s in sorted(w.transitions)]
    assert [t.seq for t in ts] == list(range(len(ts)))  # every one from seq 0, in order
    assert all(len(t.obs) == 4 and len(t.next_obs) == 4 and len(t.action) == 1 for t in ts)
    assert all(t.task == "InvertedPendulum-v5" and t.actor_id == "actor0" for t in ts)
    assert all(-3.0 <= t.action[0] <= 3.0 for t in ts)
    ends = [t for t in ts if t.terminated]
    assert ends, "random warm-up actions drop the pole: episodes end"
    assert all(abs(t.next_obs[1]) > 0.2 for t in ends)  # the termination function's rule
    assert all(abs(t.next_obs[1]) <= 0.2 for t in ts if not t.terminated)
    assert {t.true_reward for t in ts} <= {0.0, 1.0}  # the stand-in's reward topic (InvertedPendulum: 1 while up)
    for a, b in zip(ts, ts[1:], strict=False):  # episodes: steps count up from 0, a new one after each end
        if a.terminated or a.truncated:
            assert b.step == 0 and b.episode_id > a.episode_id
        elif b.episode_id == a.episode_id:
            assert b.step == a.step + 1 and np.allclose(b.obs, a.next_obs)
    windows = [t.reward for t in ts if t.episode_id == ts[-1].episode_id - 1]
    assert sum(windows) == pytest.approx(sum(t.true_reward for t in ts if t.episode_id == ts[-1].episode_id - 1))

    # e-stop: the robot is held (zero command every tick), no transitions, until it is released
    w.estop.publish(Bool(data=True))
    probe.spin_until(lambda: w.state("bridge") == "paused", 20, "the bridge to pause on the e-stop", logs)
    held_from = len(w.commands)
    probe.spin_until(lambda: len(w.commands) >= held_from + 3, 20, "hold commands")
    seen = max(w.transitions)
    probe.spin_until(lambda: len(w.commands) >= held_from + 15, 20, "more hold commands")
    assert max(w.transitions) == seen and w.commands[held_from:] == [0.0] * (len(w.commands) - held_from)
    w.estop.publish(Bool(data=True))  # still engaged: nothing changes
    w.estop.publish(Bool(data=False))
    probe.spin_until(lambda: max(w.transitions) >= seen + 5, 30, "transitions after the release", logs)
    first = w.transitions[seen + 1]
    assert first.step == 0 and first.episode_id > w.transitions[seen].episode_id  # a new episode, after a reset

    # the actor stops answering (SIGSTOP): every step gets the hold command (zero), recorded with policy version 0
    os.kill(actor.pid, signal.SIGSTOP)
    try:
        start = max(w.transitions)
        probe.spin_until(lambda: max(w.transitions) >= start + 20, 30, "transitions while the actor is stopped", logs)
        late = [w.transitions[s] for s in range(start + 3, max(w.transitions) + 1)]
        assert all(t.action[0] == 0.0 and t.policy_version == 0 for t in late)
    finally:
        os.kill(actor.pid, signal.SIGCONT)
    resumed = max(w.transitions)
    probe.spin_until(
        lambda: any(w.transitions[s].action[0] != 0.0 for s in range(resumed + 1, max(w.transitions) + 1)),
        30,
        "answers again after SIGCONT",
        logs,
    )
    probe.spin_until(lambda: "late" in bridge.log(), 10, "the bridge's late count in its log")
    assert "no answer to request" in bridge.log()


@pytest.mark.dds
def test_unknown_joint_and_wrong_type_exit_2_before_anything_moves(nodes, probe, tmp_path):
    run = dict(RUN, total_steps=100)
    w = Watch(probe)
    cfg = robot_yaml(
        tmp_path,
        observation={
            "sources": [
                {"type": "joint_state", "topic": "/joint_states", "field": "position", "joints": ["slider", "pole"]},
                {"type": "joint_state", "topic": "/joint_states", "field": "velocity", "joints": ["slider", "hinge"]},
            ]
        },
    )
    nodes("standin_robot", {"task": "InvertedPendulum-v5", "rate_hz": 50.0})
    bridge = nodes("robot_bridge", dict(run, robot=str(cfg)), name="bridge")
    assert bridge.wait(60) == 2
    fatal = [line for line in bridge.log().splitlines() if "[FATAL]" in line]
    assert fatal == [
        "[FATAL] observation.sources[0] (joint_state /joint_states): joint 'pole' is not in the "
        "JointState (its joints: slider, hinge)"
    ]
    assert all(c == 0.0 for c in w.commands)  # at most the hold went out

    other = probe.node.create_publisher(String, "/joint_states2", 10)
    cfg2 = robot_yaml(
        tmp_path,
        tick_on="/joint_states2",  # never a JointState there: the watchdog timer's step finds the wrong type
        observation={
            "sources": [
                {"type": "joint_state", "topic": "/joint_states2", "field": "position", "joints": ["slider", "hinge"]},
                {"type": "joint_state", "topic": "/joint_states2", "field": "velocity", "joints": ["slider", "hinge"]},
            ]
        },
    )
    bridge2 = nodes("robot_bridge", dict(run, robot=str(cfg2)), name="bridge2")
    probe.spin_until(
        lambda: bridge2.proc.poll() is not None,
        60,
        "the bridge to refuse the String topic",
        lambda: bridge2.log()[-2000:],
    )
    assert other is not None and bridge2.proc.returncode == 2
    fatal = [line for line in bridge2.log().splitlines() if "[FATAL]" in line]
    assert fatal == [
        "[FATAL] observation.sources[0]: /joint_states2: a node publishes std_msgs/msg/String there; "
        "the robot config expects sensor_msgs/msg/JointState"
    ]


@pytest.mark.dds
@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGTERM], ids=["SIGKILL", "SIGTERM"])
def test_bridge_killed_and_restarted_resumes_from_its_checkpoint(nodes, probe, tmp_path, sig):
    """The bridge stopped mid-run and started again with the same parameters, the stand-in robot, learner and actor
    left running; the run ends cleanly and the learner consumed every seq 0..total-1 once. SIGKILL (a crash): no
    final checkpoint, so the new bridge resumes from the last periodic one, behind what the learner holds, and
    numbers on from the learner's position. SIGTERM (a stop, as the launcher's): the final checkpoint is exact and
    the seqs go on from it."""
    total = 400
    ckpt = tmp_path / "ckpt"
    run = dict(
        RUN,
        total_steps=total,
        warmup_steps=100,
        run_id="bridgekill",
        results=str(tmp_path / "results.csv"),
        checkpoint_dir=str(ckpt),
        checkpoint_interval=100,
    )
    cfg = robot_yaml(tmp_path)
    robot = nodes("standin_robot", {"task": "InvertedPendulum-v5", "rate_hz": 50.0})
    learner = nodes("learner_node", run, name="learner")
    actor = nodes("actor_node", run, name="actor")
    params = dict(run, robot=str(cfg), transition_readers=2)
    first = bridge = nodes("robot_bridge", params, name="bridge")
    w = Watch(probe)
    logs = lambda: "\n".join(f"--- {p.name}\n{p.log()[-2500:]}" for p in (bridge, actor, learner, robot))  # noqa: E731

    probe.spin_until(
        lambda: len(w.transitions) >= 150 and (ckpt / "bridge_actor0.json").exists(),
        TIMEOUT,
        "150 transitions and the bridge's checkpoint",
        logs,
    )
    first.kill(sig)
    assert first.wait(30) == (-signal.SIGKILL if sig == signal.SIGKILL else 0), first.log()[-3000:]
    sent = max(w.transitions)
    bridge = nodes("robot_bridge", params, name="bridge")
    probe.spin_until(
        lambda: not learner.alive() and not bridge.alive(), TIMEOUT, "the learner and the bridge to exit", logs
    )
    assert learner.proc.returncode == 0 and bridge.proc.returncode == 0, logs()
    log, blog = learner.log(), bridge.log()
    assert f"consumed per actor: actor0 {total} (seq 0..{total - 1})" in log, log[-3000:]
    assert "resumed from" in blog, blog[-3000:]
    resumed_at = int(blog.split("bridge_actor0.json at step ")[1].split(" ")[0])
    if sig == signal.SIGKILL:
        assert resumed_at % 100 == 0 and 100 <= resumed_at <= sent, (resumed_at, sent)  # the last periodic one
        assert "numbering on from seq" in blog  # the learner held what was sent after the checkpoint
    else:
        stopped_at = int(first.log().split("stopped: checkpoint at step ")[1].split(" ")[0])
        assert resumed_at == stopped_at and 150 <= stopped_at < total, (resumed_at, stopped_at)  # exact
        assert "numbering on from seq" not in blog
    assert sorted(w.transitions) == list(range(total)) and sent < total - 1
    for text in (log, first.log(), blog):
        assert "Traceback" not in text and "[FATAL]" not in text


@pytest.mark.parametrize(
    "change,line",
    [
        ({"action": {"controller": None}}, "robot config {path}: action.controller: missing field"),
        (
            {"episode": {"max_step": 5}},
            "robot config {path}: episode.max_step: unknown field (known here: end_topic, "
            "max_steps, reset_service, reset_timeout, termination)",
        ),
    ],
)
def test_bad_yaml_is_one_line_exit_2(change, line, tmp_path):
    data = yaml.safe_load(STANDIN_IP.read_text())
    for section, values in change.items():
        for k, v in values.items():
            if v is None:
                data[section].pop(k)
            else:
                data[section][k] = v
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(data))
    bin_dir = Path(sys.executable).parent
    node = subprocess.run(
        [str(bin_dir / "robot_bridge"), "--ros-args", "-p", f"robot:={path}"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert node.returncode == 2 and node.stderr.strip() == "[FATAL] " + line.format(path=path)
    launch = subprocess.run(
        [str(bin_dir / "dac-launch"), f"robot:={path}", f"output:={tmp_path / 'run'}"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert launch.returncode == 2 and launch.stderr.strip() == "dac-launch: " + line.format(path=path)
    assert not (tmp_path / "run").exists()  # nothing claimed, nothing started


def test_bad_checkpoint_is_one_line_exit_2(tmp_path):
    """An unreadable bridge checkpoint: one [FATAL] line naming the file, exit 2, before anything is published."""
    ckpt = tmp_path / "ckpt"
    ckpt.mkdir()
    bad = ckpt / "bridge_actor0.json"
    bad.write_text('{"actor_id": "actor0"')
    node = subprocess.run(
        [
            str(Path(sys.executable).parent / "robot_bridge"),
            "--ros-args",
            "-p",
            f"robot:={STANDIN_IP}",
            "-p",
            "task:=InvertedPendulum-v5",
            "-p",
            "mode:=free",
            "-p",
            "rerun:=none",
            "-p",
            f"checkpoint_dir:={ckpt}",
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    fatal = [line for line in (node.stdout + node.stderr).splitlines() if "[FATAL]" in line]
    assert node.returncode == 2 and len(fatal) == 1, node.stderr
    assert fatal[0].startswith(f"[FATAL] {bad}: cannot resume the robot bridge from it (JSONDecodeError(")


@pytest.mark.dds
def test_launch_robot_runs_learner_actor_bridge_and_standin_to_the_end(domain_id, probe, tmp_path):
    w = Watch(probe)
    out = tmp_path / "run"
    args = [
        f"robot:={STANDIN_IP}",
        "algorithm:=sac",
        "total_steps:=250",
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
    assert "[launch] robot: exit code 0 (clean shutdown)" in text
    assert "consumed per actor: actor0 250 (seq 0..249)" in text
    probe.spin_until(lambda: len(w.transitions) == 250, 10, "every transition seen by the probe")
    assert sorted(w.transitions) == list(range(250))
    assert "mode:=free" in " ".join(__import__("json").loads((out / "launch.json").read_text())["commands"]["learner"])


# The pendulum under a fixed command, InvertedPendulum-v5, 100 episodes (seeds 0-99): zero (the bridge's hold)
# keeps it up 24.4 +- 6.1 steps (sample std; at most 57), uniform random commands 5.6 +- 4.2 (at most 22).
FIXED_COMMAND_BEST = 57


@pytest.mark.dds
def test_sac_through_the_bridge_at_50_hz_learns_to_hold_the_pendulum_longer_than_any_fixed_command(
    domain_id, probe, tmp_path
):
    """The whole robot path learns: SAC trained only on what the bridge makes of the stand-in robot's JointState,
    reward and termination topics, free-running at 50 Hz, holds the pendulum up longer in its deterministic
    evaluation episodes at step 4000 (run by the bridge on the stand-in, with the policy of the learner's last
    update) than any of 100 zero-command episodes did. (Holding it to the time limit takes about 15000 steps at
    Table 1's 2x256: docs/robot.md, "Measured".)"""
    out = tmp_path / "run"
    args = [
        f"robot:={STANDIN_IP}",
        "algorithm:=sac",
        "seed:=0",
        "reward_delay:=1",  # the reward as it comes (the delayed-reward protocol's N = 10 learns far slower)
        "total_steps:=4000",
        "warmup_steps:=1000",
        "eval_interval:=4000",
        "eval_episodes:=3",
        "hidden:=[64,64]",
        "compile:=false",
        "rerun:=none",
        "progress:=0",
        f"output:={out}",
    ]
    code, text = probe.run(
        [str(Path(sys.executable).parent / "dac-launch"), *args], tmp_path / "launch.log", 400, "the launch to finish"
    )
    assert code == 0, text[-4000:]
    assert "consumed per actor: actor0 4000 (seq 0..3999)" in text
    rows = [r for r in csv.DictReader((out / "results.csv").open()) if int(r["env_step"]) == 4000]
    assert len(rows) == 1, text[-4000:]
    returns = [float(x) for x in rows[0]["returns"].strip("[]").split(",")]
    assert len(returns) == 3
    # the final evaluation waited for every update the 4000 steps allow (1 per step after the warm-up) and acted
    # with the policy of the last one, however far the learner was behind in real time
    done = re.search(r"done: 4000 transitions, (\d+) updates, policy v(\d+)", text)
    assert done is not None and int(done[1]) == 4000 - 1000 + 1, text[-4000:]
    assert int(rows[0]["policy_version"]) == int(done[2]), (rows[0], done[0])
    assert float(rows[0]["mean_return"]) > FIXED_COMMAND_BEST, (rows[0], text[-3000:])
