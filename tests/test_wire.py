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
from dac_ros.types import TRANSITION_WIRE, Transition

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
    bad = bytearray(data)
    bad[-1] = 7  # truncated's byte
    with pytest.raises(ValueError, match="not 0 or 1"):
        decode_transition(bytes(bad))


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
