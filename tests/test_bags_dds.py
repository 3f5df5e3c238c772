"""`dac-bag play` and `dac-bag record` over real DDS, between processes (docs/bags.md, "Commands"): every
demonstration transition arrives exactly once at a subscriber started before the player and at one
started after it (transient_local), with the end marker; a recording of the stream equals the bag."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from dac_ros import bags

pytestmark = pytest.mark.dds

TESTS = Path(__file__).resolve().parent
sys.path.insert(0, str(TESTS))
from test_bags import assert_same_transitions, legacy_bag, rosbags_typestore, synthetic_transitions  # noqa: E402

BIN = Path(sys.executable).parent
SUBSCRIBER = r'''
"""Counts Transition seqs on /dac/demonstrations and end markers on /dac/status; writes them as JSON."""
import json, sys, time
import rclpy
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from dac_msgs.msg import Status, Transition

out, expected, timeout = sys.argv[1], int(sys.argv[2]), float(sys.argv[3])
rclpy.init()
node = rclpy.create_node("demo_listener")
latched = dict(reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
seqs, markers = [], []
node.create_subscription(Transition, "/dac/demonstrations", lambda m: seqs.append(m.seq),
                         QoSProfile(history=HistoryPolicy.KEEP_ALL, **latched))
node.create_subscription(Status, "/dac/status", lambda m: markers.append(
    {"node": m.node, "state": m.state, "accepted": m.accepted, "demo_size": m.demo_size}),
    QoSProfile(depth=100, **latched))
print("ready", flush=True)
t0 = time.monotonic()
while time.monotonic() - t0 < timeout and not (len(seqs) >= expected and markers):
    rclpy.spin_once(node, timeout_sec=0.05)
t_end = time.monotonic() + 0.5
while time.monotonic() < t_end:  # anything arriving twice would arrive now
    rclpy.spin_once(node, timeout_sec=0.05)
json.dump({"seqs": seqs, "markers": markers}, open(out, "w"))
node.destroy_node()
rclpy.shutdown()
'''


def dds_env(offset: int = 0) -> dict[str, str]:
    """The environment of scripts/env.sh with a ROS_DOMAIN_ID of this test run's own."""
    env = dict(os.environ)
    env["AMENT_PREFIX_PATH"] = os.pathsep.join(p for p in (sys.prefix, env.get("AMENT_PREFIX_PATH")) if p)
    env.setdefault("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp")
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env["ROS_DOMAIN_ID"] = str(10 + (os.getpid() + offset) % 90)
    env["PYTHONUNBUFFERED"] = "1"
    return env


class Proc:
    """A child process whose output lines are collected by a thread (so waiting for a line never blocks)."""

    def __init__(self, name: str, cmd: list[str], env: dict[str, str]):
        self.name, self.lines = name, []
        self.p = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        for line in self.p.stdout:
            self.lines.append(line.rstrip())

    def wait_for(self, text: str, timeout: float) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if any(text in line for line in self.lines):
                return
            if self.p.poll() is not None:
                time.sleep(0.2)  # let the reader thread drain the pipe
                if any(text in line for line in self.lines):
                    return
                break
            time.sleep(0.05)
        pytest.fail(f"{self.name}: no line with {text!r} within {timeout} s; output:\n" + "\n".join(self.lines))

    def wait(self, timeout: float) -> int:
        try:
            return self.p.wait(timeout)
        except subprocess.TimeoutExpired:
            pytest.fail(f"{self.name} did not exit within {timeout} s; output:\n" + "\n".join(self.lines))

    def output(self) -> str:
        return "\n".join(self.lines)


@pytest.fixture
def procs():
    started: list[Proc] = []
    yield started
    for proc in started:  # always: kill what this test started, by pid
        if proc.p.poll() is None:
            proc.p.terminate()
            try:
                proc.p.wait(5)
            except subprocess.TimeoutExpired:
                proc.p.kill()
                proc.p.wait(5)


def test_play_to_early_and_late_subscribers_and_record(tmp_path, procs):
    ts = synthetic_transitions(lengths=(40, 25, 35), obs_dim=11, act_dim=3, task="Hopper-v5")
    bag = bags.write_demonstration_bag(tmp_path / "demo", ts, {"recorder": "tests"})
    n, k = len(ts), 30
    env = dds_env()
    script = tmp_path / "listener.py"
    script.write_text(SUBSCRIBER)
    dac_bag = str(BIN / "dac-bag")

    def start(name: str, *cmd: str) -> Proc:
        procs.append(Proc(name, list(cmd), env))
        return procs[-1]

    early = start("early listener", sys.executable, str(script), str(tmp_path / "early.json"), str(n), "120")
    recorder = start("recorder", dac_bag, "record", "-o", str(tmp_path / "rec"), bags.DEMO_TOPIC, "/dac/status")
    early.wait_for("ready", 60)
    player = start(
        "player",
        dac_bag,
        "play",
        str(bag),
        "--rate",
        "0",
        "--wait-for-subscribers",
        "2",
        "--wait-timeout",
        "90",
        "--linger",
        "120",
    )
    player.wait_for(f"published {n} messages ({n} demonstration transitions)", 120)
    late = start("late listener", sys.executable, str(script), str(tmp_path / "late.json"), str(n), "90")
    late_recorder = start(
        "late recorder", dac_bag, "record", "-o", str(tmp_path / "rec_late"), bags.DEMO_TOPIC, "--max-messages", str(k)
    )

    for listener, file in ((early, "early.json"), (late, "late.json")):
        assert listener.wait(120) == 0, listener.output()
        got = json.loads((tmp_path / file).read_text())
        assert sorted(got["seqs"]) == list(range(n)), f"{listener.name}: {len(got['seqs'])} of {n}"
        assert len(got["seqs"]) == n, f"{listener.name}: duplicates"
        assert {"node": "bag_player", "state": "done", "accepted": n, "demo_size": n} in got["markers"]

    assert late_recorder.wait(90) == 0, late_recorder.output()  # stopped by itself after k messages
    assert [t.seq for t in bags.read_transitions(tmp_path / "rec_late")] == list(range(k))

    recorder.p.send_signal(signal.SIGINT)  # Ctrl-C: the recording must be finalised
    assert recorder.wait(60) == 0, recorder.output()
    assert "stopped by SIGINT" in recorder.output()
    assert_same_transitions(bags.read_transitions(tmp_path / "rec"), ts)
    info = bags.bag_info(tmp_path / "rec")
    counts = {t["name"]: t["count"] for t in info["topics"]}
    assert counts == {bags.DEMO_TOPIC: n, "/dac/status": 1}
    offered = {t["name"]: t["offered_qos_profiles"][0] for t in info["topics"]}[bags.DEMO_TOPIC]
    assert (offered["reliability"], offered["durability"]) == ("reliable", "transient_local")  # DDS has no depth
    from rosbags.rosbag2 import Reader

    store = rosbags_typestore()
    with Reader(tmp_path / "rec") as reader:  # the recording is a rosbag2 bag for an independent reader too
        seqs = [
            store.deserialize_cdr(raw, c.msgtype).seq for c, _, raw in reader.messages() if c.topic == bags.DEMO_TOPIC
        ]
    assert seqs == list(range(n))

    player.p.send_signal(signal.SIGTERM)  # lingering: stops at once, cleanly
    assert player.wait(30) == 0, player.output()


def test_a_bag_recorded_before_the_header_plays_in_full_to_a_subscriber_of_todays_transition(tmp_path, procs):
    """The shipped bags (bags/*/) have the Transition layout without std_msgs/Header: played raw, rclpy would drop
    every one of them (its CDR does not deserialize as today's type) and the learner would wait for ever."""
    ts = synthetic_transitions(lengths=(30, 20), obs_dim=11, act_dim=3, task="Hopper-v5")
    bag = legacy_bag(tmp_path / "old", [bags.encode_transition(t, header=False) for t in ts])
    assert bags.bag_info(bag)["demonstrations"]["header"] is False
    n, env = len(ts), dds_env(1)
    script = tmp_path / "listener.py"
    script.write_text(SUBSCRIBER)
    procs.append(Proc("listener", [sys.executable, str(script), str(tmp_path / "got.json"), str(n), "120"], env))
    listener = procs[-1]
    listener.wait_for("ready", 60)
    cmd = [str(BIN / "dac-bag"), "play", str(bag), "--rate", "0", "--wait-for-subscribers", "1", "--linger", "60"]
    procs.append(Proc("player", cmd, env))
    player = procs[-1]
    player.wait_for(f"published {n} messages ({n} demonstration transitions)", 120)
    assert listener.wait(120) == 0, listener.output()
    got = json.loads((tmp_path / "got.json").read_text())
    assert sorted(got["seqs"]) == list(range(n)) and len(got["seqs"]) == n, f"{len(got['seqs'])} of {n}"
    player.p.send_signal(signal.SIGTERM)
    assert player.wait(30) == 0, player.output()


def test_cdr_codec_matches_rclpy_serialization():
    from dac_msgs.msg import Transition as TransitionMsg
    from rclpy.serialization import deserialize_message, serialize_message

    for t in synthetic_transitions(lengths=(3,), actor_id="actor-é", obs_dim=5, act_dim=2):
        msg = deserialize_message(bags.encode_transition(t), TransitionMsg)
        assert (msg.seq, msg.actor_id, msg.step, msg.task, msg.truncated) == (
            t.seq,
            t.actor_id,
            t.step,
            t.task,
            t.truncated,
        )
        assert np.asarray(msg.next_obs, np.float32).tobytes() == t.next_obs.tobytes()
        assert np.float32(msg.reward) == np.float32(t.reward)
        back = bags.decode_transition(serialize_message(msg))  # rclpy's bytes (its padding is not zeroed)
        assert_same_transitions([back], [t])


def test_names_and_qos_agree_with_the_topics_module():
    from rclpy.qos import DurabilityPolicy, ReliabilityPolicy

    from dac_ros.ros import bag_cli, topics
    from dac_ros.ros.bag_io import player_qos, qos_to_rosbag2

    assert bags.DEMO_TOPIC == topics.DEMONSTRATIONS and topics.TYPES[topics.DEMONSTRATIONS] == bags.TRANSITION_TYPE
    assert bag_cli.PLAYER_NODE == topics.DEMOS_DONE_NODE
    qos = player_qos(250)
    assert qos.reliability == ReliabilityPolicy.RELIABLE and qos.durability == DurabilityPolicy.TRANSIENT_LOCAL
    d = qos_to_rosbag2(qos)
    assert (d["history"], d["depth"], d["durability"]) == ("keep_last", 250, "transient_local")
    assert bags.parse_qos_profiles(bags.dump_qos_profiles([d])) == [d]
