"""Every dac_msgs type survives a real DDS hop between two processes bit for bit, and the conversions
to and from the library dataclasses lose nothing (special floats included)."""

from __future__ import annotations

import os
import struct
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import rclpy  # noqa: F401  (fail loudly, not skip, when ROS is not importable)
from dac_msgs import msg as dac_msgs
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message, serialize_message

from dac_ros.ros import convert
from dac_ros.ros.checks import Counters
from dac_ros.run.evaluation import EpisodeRecord, EvaluationRecord
from dac_ros.run.simloop import ActRequest
from dac_ros.types import Transition
from dac_ros.weights import PolicyWeights

QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
SPECIAL = np.array([0.0, -0.0, np.inf, -np.inf, np.nan, 1e-45, 3.4028235e38, -1.1754944e-38], dtype=np.float32)


def floats(rng: np.random.Generator, n: int) -> np.ndarray:
    return np.concatenate([SPECIAL, rng.standard_normal(n).astype(np.float32)])


def sample_records(seed: int = 7) -> dict[str, object]:
    """One library record per message type, with awkward values (NaN, -0, huge ints, unicode)."""
    rng = np.random.default_rng(seed)
    transition = Transition(
        2**63 + 5,
        "actör-0",
        -1,
        2**32 - 1,
        2**64 - 1,
        "Hopper-v5",
        floats(rng, 11),
        floats(rng, 3),
        float(np.float32(-0.125)),
        float(np.float32(1e-7)),
        floats(rng, 11),
        True,
        False,
    )
    request = ActRequest(12, 3, 7, 99, True, False, floats(rng, 17))
    weights = PolicyWeights(
        9, "dac", "Ant-v5", 105, 8, '{"arch": {"kind": "TanhGaussianPolicy"}}', floats(rng, 70_000), 123456
    )
    episode = EpisodeRecord("actor0", -1, 10_000, True, 42, 3123.456789012345, -0.0, 1000)
    evaluation = EvaluationRecord("Walker2d-v5", "sac", 2**40, 20_000, 77, [1.0, float("nan"), -1e300, 5e-324], "")
    counters = Counters(1, 2, 3, 4, 5, 6, 7, 8, 2**64 - 1, "seq 5 from 'actor0': non-finite obs[3]=nan")
    return {
        "transition": transition,
        "request": request,
        "weights": weights,
        "episode": episode,
        "evaluation": evaluation,
        "counters": counters,
    }


def sample_messages(seed: int = 7) -> dict[str, object]:
    """The messages built from sample_records by dac_ros.ros.convert, one per type."""
    r = sample_records(seed)
    obs = convert.request_to_msg(r["request"], "actor0", 5)
    return {
        "Transition": convert.transition_to_msg(r["transition"]),
        "Observation": obs,
        "Action": convert.action_msg(obs, "actor0", floats(np.random.default_rng(seed), 3), 5),
        "PolicyWeights": convert.weights_to_msg(r["weights"]),
        "EpisodeResult": convert.episode_to_msg(r["episode"]),
        "EvaluationResult": convert.evaluation_to_msg(r["evaluation"]),
        "Status": convert.status_msg("learner", "training", r["counters"], 1, 2, 3, 4, 5),
        "TrainerAck": convert.ack_msg("actor0", 2**64 - 1, 1, 2, 3),
    }


def field_bits(message) -> dict[str, object]:
    """Every field of `message` as exact bits: floats and float arrays as their bytes (NaN payloads and -0.0
    included), the rest as they are. (Serialized CDR is not comparable byte for byte: the padding between
    fields is not initialised.)"""
    out = {}
    for name, kind in message.get_fields_and_field_types().items():
        value = getattr(message, name)
        if kind.startswith("sequence<float>") or kind.startswith("sequence<double>"):
            value = (str(kind), bytes(memoryview(value)))
        elif kind in ("float", "double"):
            value = struct.pack("<f" if kind == "float" else "<d", value)
        out[name] = value
    return out


def publish_main(out_dir: str) -> None:
    """Publisher process: publish every sample message (latched) and write its serialized bytes."""
    ctx = rclpy.context.Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node("roundtrip_publisher", context=ctx)
    pubs = []
    for name, message in sample_messages().items():
        Path(out_dir, f"{name}.cdr").write_bytes(serialize_message(message))
        pub = node.create_publisher(type(message), f"/roundtrip/{name}", QOS)
        pub.publish(message)
        pubs.append(pub)
    Path(out_dir, "ready").write_text("1")
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and not Path(out_dir, "stop").exists():
        time.sleep(0.05)  # DDS serves the latched messages from its own threads
    node.destroy_node()
    rclpy.try_shutdown(context=ctx)


def test_convert_round_trip_in_process():
    """Library record -> message -> library record is the identity (bitwise for float arrays)."""
    r = sample_records()
    t = convert.msg_to_transition(convert.transition_to_msg(r["transition"]))
    for f in ("obs", "action", "next_obs"):
        assert getattr(t, f).tobytes() == getattr(r["transition"], f).tobytes()
    assert (t.seq, t.actor_id, t.episode_id, t.step, t.policy_version) == (
        2**63 + 5,
        "actör-0",
        -1,
        2**32 - 1,
        2**64 - 1,
    )
    assert np.float32(t.reward) == np.float32(-0.125) and t.terminated and not t.truncated
    w = convert.msg_to_weights(convert.weights_to_msg(r["weights"]))
    assert w.data.dtype == np.float32 and w.data.tobytes() == r["weights"].data.tobytes()
    assert (w.version, w.layout, w.update_step) == (9, r["weights"].layout, 123456)
    e = convert.msg_to_episode(convert.episode_to_msg(r["episode"]))
    assert e == r["episode"]
    ev = convert.msg_to_evaluation(convert.evaluation_to_msg(r["evaluation"]))
    assert np.array(ev.returns).tobytes() == np.array(r["evaluation"].returns).tobytes()
    req = convert.msg_to_request(convert.request_to_msg(r["request"], "actor0"))
    assert req.obs.tobytes() == r["request"].obs.tobytes() and req.seq == 12 and req.evaluation
    # episode ids are int64 in the messages: an evaluation episode's -1 is -1 on the wire, no two's complement
    for name in ("Transition", "Observation", "Action", "EpisodeResult"):
        assert getattr(dac_msgs, name).get_fields_and_field_types()["episode_id"] == "int64", name
    assert convert.transition_to_msg(r["transition"]).episode_id == -1
    assert convert.episode_to_msg(r["episode"]).episode_id == -1
    obs = convert.request_to_msg(ActRequest(0, -1, 0, 0, True, False, floats(np.random.default_rng(0), 2)), "a")
    assert obs.episode_id == -1 and convert.msg_to_request(obs).episode_id == -1
    assert convert.action_msg(obs, "a", np.zeros(1, np.float32), 0).episode_id == -1


@pytest.mark.dds
def test_every_message_type_round_trips_bit_for_bit(domain_id, probe, tmp_path):
    expected = sample_messages()
    received: dict[str, object] = {}
    for name, message in expected.items():
        probe.node.create_subscription(
            type(message), f"/roundtrip/{name}", lambda m, name=name: received.setdefault(name, m), QOS
        )
    code = "import sys; sys.path.insert(0, sys.argv[1]); import test_ros_messages as t; t.publish_main(sys.argv[2])"
    log = open(tmp_path / "publisher.log", "w")
    proc = subprocess.Popen(
        [sys.executable, "-c", code, str(Path(__file__).parent), str(tmp_path)],
        stdout=log,
        stderr=subprocess.STDOUT,
        env=dict(os.environ),
    )
    try:
        probe.spin_until(
            lambda: len(received) == len(expected),
            60,
            "every message type",
            lambda: f"got {sorted(received)}; publisher log:\n{(tmp_path / 'publisher.log').read_text()}",
        )
    finally:
        (tmp_path / "stop").write_text("1")
        proc.wait(20)
        log.close()
    for name, message in received.items():
        sent = deserialize_message((tmp_path / f"{name}.cdr").read_bytes(), type(message))
        assert field_bits(sent) == field_bits(expected[name]), f"{name}: the publisher built another message"
        assert field_bits(message) == field_bits(sent), f"{name} changed on the way"
    # ... and the library records come back out of the received messages unchanged.
    r = sample_records()
    t = convert.msg_to_transition(received["Transition"])
    assert t.obs.tobytes() == r["transition"].obs.tobytes() and t.episode_id == -1
    w = convert.msg_to_weights(received["PolicyWeights"])
    assert w.data.tobytes() == r["weights"].data.tobytes() and w.data.size == 70_008
    assert convert.msg_to_episode(received["EpisodeResult"]) == r["episode"]
    assert received["Status"].last_seq == 2**64 - 1 and received["TrainerAck"].seq == 2**64 - 1
    assert np.array(received["EvaluationResult"].returns).tobytes() == np.array(r["evaluation"].returns).tobytes()
    assert isinstance(received["Observation"], dac_msgs.Observation)
