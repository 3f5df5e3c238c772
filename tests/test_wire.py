"""The one wire table of Transition (types.TRANSITION_WIRE): the dataclass, the .msg, the bags' schema check, the
ROS conversion, the CDR codec and the sim's JSON log all agree with it, and each round trip is exact."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from dac_ros.bags import TRANSITION_FIELDS, msg_fields
from dac_ros.bags.cdr import decode_transition, encode_transition
from dac_ros.link.store import transition_from_json, transition_to_json
from dac_ros.types import NO_HEADER, TRANSITION_WIRE, Header, Transition

ROOT = Path(__file__).resolve().parent.parent


def sample() -> Transition:
    rng = np.random.default_rng(3)
    return Transition(
        2**40 + 7,
        "pair3",
        -5,
        999,
        2**33,
        "Hopper-v5",
        rng.normal(size=11).astype(np.float32),
        rng.uniform(-1, 1, 3).astype(np.float32),
        1.25,
        -0.5,
        rng.normal(size=11).astype(np.float32),
        True,
        False,
        Header(1_766_000_000 * 10**9 + 123_456_789, "base_link"),
    )


def same(a: Transition, b: Transition) -> bool:
    return all(
        np.array_equal(x, y) if isinstance(x, np.ndarray) else x == y
        for x, y in zip(dataclasses.astuple(a), dataclasses.astuple(b))
    )


def test_the_dataclass_the_msg_and_the_bag_schema_are_the_wire_table():
    assert [f.name for f in dataclasses.fields(Transition)] == [n for n, _ in TRANSITION_WIRE]
    assert msg_fields((ROOT / "msgs/msg/Transition.msg").read_text()) == [(k, n) for n, k in TRANSITION_WIRE]
    assert TRANSITION_FIELDS == [(k, n) for n, k in TRANSITION_WIRE]


def test_cdr_and_json_round_trips_are_exact_and_malformed_cdr_is_one_error():
    t = sample()
    data = encode_transition(t)
    assert same(decode_transition(data), t)
    assert same(transition_from_json(transition_to_json(t)), t)
    with pytest.raises(ValueError, match="ends inside a field"):
        decode_transition(data[:-5])
    old = encode_transition(t, header=False)  # the layout recorded before the header: the same bytes, less it
    assert data.startswith(old) and len(data) == len(old) + (-(len(old) - 4) % 4) + 8 + 4 + len("base_link") + 1
    assert same(decode_transition(old, header=False), dataclasses.replace(t, header=NO_HEADER))
    with pytest.raises(ValueError, match="ends inside a field"):
        decode_transition(old)  # read as the current layout, the header is missing
    bad = bytearray(old)
    bad[-1] = 7  # truncated's byte
    with pytest.raises(ValueError, match="not 0 or 1"):
        decode_transition(bytes(bad), header=False)
    # a sim log written before the header resumes, its transitions without one
    logged = {k: v for k, v in transition_to_json(t).items() if k != "header"}
    assert transition_from_json(logged).header == NO_HEADER


def test_ros_conversion_round_trip_and_cdr_equals_the_ros_serialisation():
    from dac_msgs import msg as dac_msgs
    from rclpy import serialization as rclpy_serialization

    from dac_ros.ros.convert import msg_to_transition, transition_to_msg

    t = sample()
    m = transition_to_msg(t)
    assert same(msg_to_transition(m), t)
    # what rclpy serialises decodes to t (its alignment padding is not zeroed, so the bytes are compared as fields)
    assert same(decode_transition(rclpy_serialization.serialize_message(m)), t)
    assert same(
        msg_to_transition(rclpy_serialization.deserialize_message(encode_transition(t), dac_msgs.Transition)), t
    )


def test_the_sim_stamps_its_simulated_time_and_the_answer_carries_the_observations_header():
    """SimLoop's requests and transitions carry the simulated time of the training steps before them (env_step x
    dt); an Observation's header goes into its Action, and both survive the ROS conversion."""
    from dac_ros.ros.convert import action_msg, msg_to_header, msg_to_request, request_to_msg
    from dac_ros.run.simloop import SimLoop

    loop = SimLoop("InvertedPendulum-v5", seed=1, total_steps=30, warmup_steps=30, eval_interval=0, eval_episodes=0)
    assert loop.dt == pytest.approx(0.04)  # frame_skip 2 x 0.02 s
    stamps = []
    for k in range(30):
        req = loop.request()
        assert req.header == Header(round(k * loop.dt * 1e9))
        obs = request_to_msg(req, "actor0")
        assert msg_to_request(obs).header == req.header
        assert msg_to_header(action_msg(obs, "actor0", np.zeros(1, np.float32), 0).header) == req.header
        out = loop.feed(np.zeros(1, np.float32))
        assert out.transition.header == req.header
        stamps.append(out.transition.header.stamp_ns)
    assert stamps == sorted(set(stamps)) and stamps[-1] == round(29 * loop.dt * 1e9)
