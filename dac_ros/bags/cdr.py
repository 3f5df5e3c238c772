"""CDR (plain XCDR1, little endian) of ROS 2 messages: dac_msgs/Transition by a flat codec of its own (one
call per demonstration step, several times faster than the generic one, byte for byte equal to mcap_ros2's),
every other type through mcap_ros2's public API (its DecoderFactory and its Writer)."""

from __future__ import annotations

import io
import struct
from collections.abc import Callable
from typing import Any

import numpy as np
from mcap.reader import make_reader
from mcap.records import Schema
from mcap.writer import CompressionType
from mcap_ros2.decoder import DecoderFactory
from mcap_ros2.writer import Writer as Ros2Writer

from dac_ros.types import Transition

_U32, _U64, _I64 = struct.Struct("<I"), struct.Struct("<Q"), struct.Struct("<q")
_F32X2 = struct.Struct("<ff")
_CDR_LE = b"\x00\x01\x00\x00"


class _CdrOut:
    """Little-endian plain CDR (XCDR1) writer with zero padding, as mcap_ros2's CdrWriter."""

    def __init__(self):
        self.buf = bytearray(_CDR_LE)

    def _align(self, n: int) -> None:
        self.buf += bytes(-(len(self.buf) - 4) % n)

    def u32(self, v: int) -> None:
        self._align(4)
        self.buf += _U32.pack(v)

    def u64(self, v: int) -> None:
        self._align(8)
        self.buf += _U64.pack(v)

    def i64(self, v: int) -> None:
        self._align(8)
        self.buf += _I64.pack(v)

    def string(self, s: str) -> None:
        b = s.encode()
        self.u32(len(b) + 1)
        self.buf += b + b"\0"

    def f32_array(self, a: np.ndarray) -> None:
        a = np.ascontiguousarray(a, dtype="<f4").reshape(-1)
        self.u32(a.size)
        self.buf += a.tobytes()


def encode_transition(t: Transition) -> bytes:
    """CDR bytes of dac_msgs/Transition `t` (byte for byte what mcap_ros2's encoder writes)."""
    w = _CdrOut()
    w.u64(t.seq)
    w.string(t.actor_id)
    w.i64(t.episode_id)
    w.u32(t.step)
    w.u64(t.policy_version)
    w.string(t.task)
    w.f32_array(t.obs)
    w.f32_array(t.action)
    w._align(4)
    w.buf += _F32X2.pack(t.reward, t.true_reward)
    w.f32_array(t.next_obs)
    w.buf += bytes((bool(t.terminated), bool(t.truncated)))
    return bytes(w.buf)


def transition_seq(data: bytes) -> int:
    """The `seq` of a CDR-encoded Transition without decoding the rest (it is the first field)."""
    return _U64.unpack_from(data, 4)[0]


def decode_transition(data: bytes) -> Transition:
    """A Transition from its CDR bytes (float arrays as float32, bit for bit); ValueError when malformed.

    Plain CDR, little endian: alignment is relative to the byte after the 4-byte encapsulation header.
    One flat function (not a field-driven reader): this runs once per demonstration step."""
    if data[:2] != b"\x00\x01":
        raise ValueError(f"not little-endian CDR (encapsulation {bytes(data[:4]).hex()})")
    try:
        (seq,) = _U64.unpack_from(data, 4)
        o = 12
        (n,) = _U32.unpack_from(data, o)
        actor_id = data[o + 4:o + 3 + n].decode() if n else ""
        o += 4 + n
        o += -(o - 4) % 8
        (episode_id,) = _I64.unpack_from(data, o)
        (step,) = _U32.unpack_from(data, o + 8)
        o += 12
        o += -(o - 4) % 8
        (policy_version,) = _U64.unpack_from(data, o)
        o += 8
        (n,) = _U32.unpack_from(data, o)
        task = data[o + 4:o + 3 + n].decode() if n else ""
        o += 4 + n
        arrays = []
        for _ in range(2):  # obs, action
            o += -(o - 4) % 4
            (n,) = _U32.unpack_from(data, o)
            arrays.append(np.frombuffer(data, "<f4", n, o + 4).astype(np.float32))
            o += 4 + 4 * n
        reward, true_reward = _F32X2.unpack_from(data, o)
        (n,) = _U32.unpack_from(data, o + 8)
        next_obs = np.frombuffer(data, "<f4", n, o + 12).astype(np.float32)
        o += 12 + 4 * n
        terminated, truncated = data[o], data[o + 1]
    except (struct.error, IndexError) as e:
        raise ValueError(f"CDR data of {len(data)} bytes ends inside a field ({e})") from None
    if terminated > 1 or truncated > 1:
        raise ValueError(f"terminated/truncated bytes are {terminated}/{truncated}, not booleans")
    return Transition(seq, actor_id, episode_id, step, policy_version, task, arrays[0], arrays[1], reward,
                      true_reward, next_obs, bool(terminated), bool(truncated))


# ---- every other type: mcap_ros2 ---------------------------------------------------------------------

def ros2_decoders() -> Callable[[str, Schema | None], Callable[[bytes], Any] | None]:
    """A `decoder_for(message_encoding, schema)` of mcap_ros2 (one DecoderFactory, which keeps a decoder per
    schema id): the function decoding CDR bytes of a ros2msg schema's type into an object with its fields,
    or None for another encoding. It raises when the definition does not parse."""
    return DecoderFactory().decoder_for


def encode_message(type_name: str, definition: str, message: Any) -> bytes:
    """CDR bytes of `message` (a dict or object with the fields of `type_name`, whose complete ros2msg
    definition is `definition`), encoded by mcap_ros2's public Writer: the one message is written to an
    in-memory MCAP and read back. For a few messages (tools, tests), not for streams."""
    buf = io.BytesIO()
    writer = Ros2Writer(buf, compression=CompressionType.NONE)
    writer.write_message("/encode", writer.register_msgdef(type_name, definition), message, log_time=0)
    writer.finish()
    buf.seek(0)
    ((_, _, record),) = list(make_reader(buf).iter_messages())
    return bytes(record.data)
