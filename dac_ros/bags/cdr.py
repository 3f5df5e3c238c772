"""CDR (plain XCDR1, little endian) of ROS 2 messages: dac_msgs/Transition by a codec of its own derived from the
wire table (types.TRANSITION_WIRE; one call per demonstration step, faster than the generic one, byte for byte equal
to mcap_ros2's),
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

from dac_ros.types import NO_HEADER, TRANSITION_WIRE, TRANSITION_WIRE_NO_HEADER, Header, Transition

_U32, _U64, _I64 = struct.Struct("<I"), struct.Struct("<Q"), struct.Struct("<q")
_TIME = struct.Struct("<iI")  # builtin_interfaces/Time: int32 sec, uint32 nanosec
_F32 = struct.Struct("<f")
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


def _write_f32(w: _CdrOut, v: float) -> None:
    w._align(4)
    w.buf += _F32.pack(v)


def _write_header(w: _CdrOut, h: Header) -> None:
    """std_msgs/Header: builtin_interfaces/Time stamp (int32 sec, uint32 nanosec), string frame_id."""
    w._align(4)
    w.buf += _TIME.pack(*divmod(int(h.stamp_ns), 10**9))
    w.string(h.frame_id)


_WRITERS: dict[str, Callable[[_CdrOut, Any], None]] = {
    "uint64": _CdrOut.u64,
    "int64": _CdrOut.i64,
    "uint32": _CdrOut.u32,
    "string": _CdrOut.string,
    "float32[]": _CdrOut.f32_array,
    "float32": _write_f32,
    "bool": lambda w, v: w.buf.append(bool(v)),
    "std_msgs/Header": _write_header,
}


def encode_transition(t: Transition, header: bool = True) -> bytes:
    """CDR bytes of dac_msgs/Transition `t` (byte for byte what mcap_ros2's encoder writes), field by field from the
    wire table (types.TRANSITION_WIRE); `header=False`: the layout recorded before the header (for tests of the
    reading of old bags)."""
    w = _CdrOut()
    for name, kind in TRANSITION_WIRE if header else TRANSITION_WIRE_NO_HEADER:
        _WRITERS[kind](w, getattr(t, name))
    return bytes(w.buf)


def transition_seq(data: bytes) -> int:
    """The `seq` of a CDR-encoded Transition without decoding the rest (it is the first field)."""
    return _U64.unpack_from(data, 4)[0]


def _read_scalar(fmt: struct.Struct, align: int) -> Callable[[bytes, int], tuple[Any, int]]:
    def read(data: bytes, o: int) -> tuple[Any, int]:
        o += -(o - 4) % align
        return fmt.unpack_from(data, o)[0], o + fmt.size

    return read


def _read_string(data: bytes, o: int) -> tuple[str, int]:
    o += -(o - 4) % 4
    (n,) = _U32.unpack_from(data, o)
    if o + 4 + n > len(data):
        raise IndexError("string runs past the end")
    if n and data[o + 3 + n] != 0:
        raise ValueError("a string without its terminating NUL")
    return (bytes(data[o + 4 : o + 3 + n]).decode() if n else ""), o + 4 + n


def _read_f32_array(data: bytes, o: int) -> tuple[np.ndarray, int]:
    o += -(o - 4) % 4
    (n,) = _U32.unpack_from(data, o)
    if o + 4 + 4 * n > len(data):
        raise IndexError(f"an array of {n} floats runs past the end")
    return np.frombuffer(data, "<f4", n, o + 4).astype(np.float32), o + 4 + 4 * n


def _read_bool(data: bytes, o: int) -> tuple[bool, int]:
    b = data[o]
    if b > 1:
        raise ValueError(f"a bool field's byte is {b}, not 0 or 1 (not a boolean)")
    return bool(b), o + 1


def _read_header(data: bytes, o: int) -> tuple[Header, int]:
    o += -(o - 4) % 4
    sec, nanosec = _TIME.unpack_from(data, o)
    frame_id, o = _read_string(data, o + _TIME.size)
    return Header(sec * 10**9 + nanosec, frame_id), o


_READERS: dict[str, Callable[[bytes, int], tuple[Any, int]]] = {
    "uint64": _read_scalar(_U64, 8),
    "int64": _read_scalar(_I64, 8),
    "uint32": _read_scalar(_U32, 4),
    "float32": _read_scalar(_F32, 4),
    "string": _read_string,
    "float32[]": _read_f32_array,
    "bool": _read_bool,
    "std_msgs/Header": _read_header,
}
_TRANSITION_READERS = tuple((name, _READERS[kind]) for name, kind in TRANSITION_WIRE)
_NO_HEADER_READERS = tuple((name, _READERS[kind]) for name, kind in TRANSITION_WIRE_NO_HEADER)


def decode_transition(data: bytes, header: bool = True) -> Transition:
    """A Transition from its CDR bytes (float arrays as float32, bit for bit); ValueError when malformed.

    Plain CDR, little endian: alignment is relative to the byte after the 4-byte encapsulation header. The fields
    are read in the wire table's order (types.TRANSITION_WIRE), one reader per ROS type. `header=False`: the layout
    recorded before the header (TRANSITION_WIRE_NO_HEADER, the shipped bags), whose Transition has NO_HEADER; which
    layout a bag holds its schema says (schema.transition_layout)."""
    if data[:2] != b"\x00\x01":
        raise ValueError(f"not little-endian CDR (encapsulation {bytes(data[:4]).hex()})")
    values: dict[str, Any] = {}
    o = 4
    name = ""
    try:
        for name, read in _TRANSITION_READERS if header else _NO_HEADER_READERS:
            values[name], o = read(data, o)
    except (struct.error, IndexError) as e:
        raise ValueError(f"CDR data of {len(data)} bytes ends inside a field ({e})") from None
    except ValueError as e:
        raise ValueError(f"field {name}: {e}") from None
    if not header:
        values["header"] = NO_HEADER
    return Transition(**values)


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
