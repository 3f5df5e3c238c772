"""Reading bags: opening one (structure, metadata.yaml against the MCAP file), streaming its messages with
every CRC checked, and `read_messages` (decoded by mcap_ros2, or raw CDR)."""

from __future__ import annotations

import io
import os
import struct
import zlib
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import yaml
from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.reader import make_reader
from mcap.records import Channel, Chunk, Message, Metadata, Schema, Statistics
from mcap.stream_reader import StreamReader

from dac_ros.bags.cdr import ros2_decoders
from dac_ros.bags.errors import (
    BagError,
    BagMetadataError,
    BagNotFoundError,
    CorruptBagError,
    EmptyBagError,
    UnknownMessageTypeError,
)
from dac_ros.bags.layout import MCAP_MAGIC, METADATA_VERSION
from dac_ros.bags.qos import parse_qos_profiles

_U64 = struct.Struct("<Q")


class BagMessage(NamedTuple):
    topic: str
    type: str
    log_time_ns: int
    message: Any
    """Decoded message (mcap_ros2 object with the type's fields), or the CDR bytes when read raw."""


@dataclass
class TopicInfo:
    name: str
    type: str
    count: int
    serialization_format: str = "cdr"
    offered_qos_profiles: list[dict] = field(default_factory=list)
    type_description_hash: str = ""


@dataclass
class _Bag:
    """A bag whose structure and metadata were checked (messages are read later, streaming)."""

    path: Path
    """What the caller named (directory or .mcap)."""
    mcap_path: Path
    metadata: dict
    """rosbag2_bagfile_information: from metadata.yaml, else the `rosbag2` record, else built."""
    has_metadata_yaml: bool
    schemas: dict[int, Schema]
    channels: dict[int, Channel]
    statistics: Statistics | None
    chunk_compression: list[str]
    library: str

    def topic(self, channel: Channel) -> TopicInfo:
        schema = self.schemas.get(channel.schema_id)
        stats = self.statistics.channel_message_counts.get(channel.id, 0) if self.statistics else 0
        return TopicInfo(
            channel.topic,
            schema.name if schema else "",
            stats,
            channel.message_encoding,
            parse_qos_profiles(
                channel.metadata.get("offered_qos_profiles", ""),
                f"{self.mcap_path}: {channel.topic}: offered_qos_profiles",
            ),
            channel.metadata.get("topic_type_hash", ""),
        )


def _load_yaml(f: Path) -> dict:
    try:
        doc = yaml.safe_load(f.read_text())
    except (yaml.YAMLError, UnicodeDecodeError) as e:
        raise BagMetadataError(f"{f}: not valid YAML ({' '.join(str(e).split())})") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("rosbag2_bagfile_information"), dict):
        raise BagMetadataError(f"{f}: no rosbag2_bagfile_information mapping")
    return doc["rosbag2_bagfile_information"]


def _meta_get(meta: dict, where: str, *keys: str) -> Any:
    v: Any = meta
    for k in keys:
        if not isinstance(v, dict) or k not in v:
            raise BagMetadataError(f"{where}: missing field {'.'.join(keys)}")
        v = v[k]
    return v


def _open(path: str | os.PathLike) -> _Bag:
    path = Path(path)
    if not path.exists():
        raise BagNotFoundError(f"{path}: no such bag (directory with metadata.yaml, or .mcap file)")
    meta_yaml: dict | None = None
    if path.is_dir():
        meta_file = path / "metadata.yaml"
        if not meta_file.is_file():
            listing = ", ".join(sorted(p.name for p in path.iterdir())[:8]) or "empty directory"
            raise BagMetadataError(f"{meta_file}: missing; {path} is not a rosbag2 bag ({listing})")
        meta_yaml = _load_yaml(meta_file)
        where = str(meta_file)
        version = _meta_get(meta_yaml, where, "version")
        if not isinstance(version, int) or not 1 <= version <= METADATA_VERSION:
            raise BagMetadataError(f"{where}: metadata version {version!r} not supported (1..{METADATA_VERSION})")
        storage = meta_yaml.get("storage_identifier")
        if storage != "mcap":
            raise BagMetadataError(f"{where}: storage_identifier {storage!r}; only mcap bags are supported")
        if meta_yaml.get("compression_mode") not in (None, "", "none", "NONE"):
            raise BagMetadataError(
                f"{where}: compression_mode {meta_yaml.get('compression_mode')!r}; file/message "
                "compression is not supported (MCAP chunk compression is)"
            )
        files = _meta_get(meta_yaml, where, "relative_file_paths")
        if not isinstance(files, list) or len(files) != 1:
            raise BagMetadataError(f"{where}: relative_file_paths {files!r}: expected exactly one .mcap file")
        mcap_path = path / Path(str(files[0])).name
        if not mcap_path.is_file():
            raise BagNotFoundError(f"{where}: lists {files[0]}, which does not exist in {path}")
    else:
        mcap_path = path
        sibling = path.parent / "metadata.yaml"
        if sibling.is_file():
            candidate = _load_yaml(sibling)
            if path.name in [Path(str(f)).name for f in candidate.get("relative_file_paths") or []]:
                meta_yaml = candidate
    bag = _read_summary(path, mcap_path)
    if meta_yaml is not None:
        _check_consistent(bag, meta_yaml, path / "metadata.yaml" if path.is_dir() else path.parent / "metadata.yaml")
        bag.metadata, bag.has_metadata_yaml = meta_yaml, True
    return bag


def _read_summary(path: Path, mcap_path: Path) -> _Bag:
    size = mcap_path.stat().st_size
    with open(mcap_path, "rb") as f:
        head = f.read(8)
        f.seek(max(0, size - 8))
        tail = f.read(8)
        if head != MCAP_MAGIC:
            raise CorruptBagError(f"{mcap_path}: not an MCAP file (starts with {head[:8]!r})")
        if size < 16 or tail != MCAP_MAGIC:
            raise CorruptBagError(
                f"{mcap_path}: truncated ({size} bytes, no MCAP end magic: the recording was "
                "not finalised or the file was cut)"
            )
        try:
            f.seek(0)
            reader = make_reader(f)
            header = reader.get_header()
            summary = reader.get_summary()
            records = list(reader.iter_metadata()) if summary is not None else []
        except Exception as e:  # mcap, struct and zstandard raise their own types on bad bytes
            raise CorruptBagError(f"{mcap_path}: corrupted MCAP summary ({type(e).__name__}: {e})") from None
    if header.profile not in ("ros2", ""):
        raise UnknownMessageTypeError(f"{mcap_path}: MCAP profile {header.profile!r}, not ros2")
    if summary is None:  # a valid MCAP without summary: collect schemas/channels by streaming
        schemas, channels, records, stats = _scan_structure(mcap_path)
        compression: list[str] = []
    else:
        schemas, channels, stats = dict(summary.schemas), dict(summary.channels), summary.statistics
        compression = sorted({ci.compression or "none" for ci in summary.chunk_indexes})
    meta = None
    for rec in records:
        if rec.name == "rosbag2" and rec.metadata.get("serialized_metadata"):
            try:
                meta = yaml.safe_load(rec.metadata["serialized_metadata"])
            except yaml.YAMLError as e:
                raise BagMetadataError(f"{mcap_path}: rosbag2 metadata record is not YAML ({e})") from None
    bag = _Bag(path, mcap_path, {}, False, schemas, channels, stats, compression, header.library)
    bag.metadata = meta if isinstance(meta, dict) else _built_metadata(bag)
    return bag


def _scan_structure(mcap_path: Path):
    schemas, channels, records = {}, {}, []
    try:
        with open(mcap_path, "rb") as f:
            for r in StreamReader(f, validate_crcs=True).records:
                if isinstance(r, Schema):
                    schemas[r.id] = r
                elif isinstance(r, Channel):
                    channels[r.id] = r
                elif isinstance(r, Metadata):
                    records.append(r)
    except Exception as e:  # mcap, struct, zlib and zstandard raise their own types on bad bytes
        raise CorruptBagError(f"{mcap_path}: corrupted ({type(e).__name__}: {e})") from None
    return schemas, channels, records, None


def _built_metadata(bag: _Bag) -> dict:
    """Metadata for a bare .mcap without a rosbag2 record, from its summary."""
    st = bag.statistics
    topics = [
        {
            "topic_metadata": {
                "name": t.name,
                "type": t.type,
                "serialization_format": t.serialization_format,
                "offered_qos_profiles": t.offered_qos_profiles,
                "type_description_hash": t.type_description_hash,
            },
            "message_count": t.count,
        }
        for t in (bag.topic(c) for c in bag.channels.values())
    ]
    start = st.message_start_time if st else 0
    return {
        "version": METADATA_VERSION,
        "storage_identifier": "mcap",
        "duration": {"nanoseconds": (st.message_end_time - start) if st else 0},
        "starting_time": {"nanoseconds_since_epoch": start},
        "message_count": st.message_count if st else 0,
        "topics_with_message_count": topics,
        "compression_format": "",
        "compression_mode": "",
        "relative_file_paths": [bag.mcap_path.name],
        "custom_data": None,
        "ros_distro": "",
    }


def _check_consistent(bag: _Bag, meta: dict, meta_file: Path) -> None:
    """metadata.yaml must describe the MCAP file: total and per-topic counts, topic types."""
    where = str(meta_file)
    count = _meta_get(meta, where, "message_count")
    topics = _meta_get(meta, where, "topics_with_message_count")
    if not isinstance(topics, list):
        raise BagMetadataError(f"{where}: topics_with_message_count is not a list")
    declared: dict[str, tuple[str, int]] = {}
    for i, t in enumerate(topics):
        name = _meta_get(t, f"{where}: topic {i}", "topic_metadata", "name")
        declared[name] = (
            _meta_get(t, f"{where}: topic {name}", "topic_metadata", "type"),
            _meta_get(t, f"{where}: topic {name}", "message_count"),
        )
        parse_qos_profiles(t["topic_metadata"].get("offered_qos_profiles"), f"{where}: {name}: offered_qos_profiles")
    actual = {bag.topic(c).name: bag.topic(c) for c in bag.channels.values()}
    for name, info in actual.items():
        if name not in declared:
            raise BagMetadataError(
                f"{where}: inconsistent with {bag.mcap_path.name}: topic {name} is in the MCAP "
                "file but not in metadata.yaml"
            )
        if declared[name][0] != info.type:
            raise BagMetadataError(
                f"{where}: inconsistent with {bag.mcap_path.name}: {name} has type "
                f"{declared[name][0]} in metadata.yaml, {info.type} in the MCAP file"
            )
        if bag.statistics is not None and declared[name][1] != info.count:
            raise BagMetadataError(
                f"{where}: inconsistent with {bag.mcap_path.name}: {name} has "
                f"{declared[name][1]} messages in metadata.yaml, {info.count} in the MCAP file"
            )
    missing = sorted(set(declared) - set(actual))
    if missing:
        raise BagMetadataError(
            f"{where}: inconsistent with {bag.mcap_path.name}: topics {missing} are not in the MCAP file"
        )
    if bag.statistics is not None and count != bag.statistics.message_count:
        raise BagMetadataError(
            f"{where}: inconsistent with {bag.mcap_path.name}: message_count {count}, the MCAP "
            f"file holds {bag.statistics.message_count}"
        )


_MESSAGE_HEADER = struct.Struct("<HIQQ")  # MCAP Message record: channel id, sequence, log time, publish time


def _chunk_records(chunk: Chunk) -> bytes:
    """The records of an MCAP chunk, decompressed and checked against the chunk's CRC."""
    if chunk.compression == "zstd":
        import zstandard

        data = zstandard.decompress(chunk.data, max_output_size=chunk.uncompressed_size)
    elif chunk.compression == "lz4":
        import lz4.frame

        data = lz4.frame.decompress(chunk.data)
    elif chunk.compression == "":
        data = chunk.data
    else:
        raise ValueError(f"chunk compression {chunk.compression!r} is not supported")
    if len(data) != chunk.uncompressed_size:
        raise ValueError(f"chunk holds {len(data)} bytes, its header says {chunk.uncompressed_size}")
    if chunk.uncompressed_crc and zlib.crc32(data) != chunk.uncompressed_crc:
        raise ValueError("chunk CRC mismatch")
    return data


def _iter_raw(bag: _Bag, topics: set[str] | None) -> Iterator[tuple[Channel, Schema | None, int, bytes]]:
    """Every message in file order, with chunk and data-section CRCs checked; then the counts against the
    summary. CorruptBagError names what broke.

    mcap's StreamReader walks the file (and checks the data-section CRC); the records inside each chunk
    are split here with one struct call per message, several times faster than letting StreamReader
    build a record object per message (a Humanoid D_E has 240k messages)."""
    n = 0
    counts: dict[int, int] = {}
    channels: dict[int, Channel] = dict(bag.channels)

    def message(channel_id: int, log_time: int, data: bytes):
        nonlocal n
        ch = channels.get(channel_id)
        if ch is None:
            raise CorruptBagError(f"{bag.mcap_path}: message {n} on unknown channel {channel_id}")
        n += 1
        counts[channel_id] = counts.get(channel_id, 0) + 1
        if topics is None or ch.topic in topics:
            return ch, bag.schemas.get(ch.schema_id), log_time, data
        return None

    try:
        with open(bag.mcap_path, "rb") as f:
            for r in StreamReader(f, emit_chunks=True, validate_crcs=True).records:
                if isinstance(r, Chunk):
                    data = _chunk_records(r)
                    o, end = 0, len(data)
                    while o < end:
                        opcode, (length,) = data[o], _U64.unpack_from(data, o + 1)
                        body, o = o + 9, o + 9 + length
                        if o > end:
                            raise ValueError(f"record of {length} bytes runs past the end of its chunk")
                        if opcode == Opcode.MESSAGE:
                            channel_id, _, log_time, _ = _MESSAGE_HEADER.unpack_from(data, body)
                            if (out := message(channel_id, log_time, data[body + 22 : o])) is not None:
                                yield out
                        elif opcode == Opcode.CHANNEL:
                            ch = Channel.read(ReadDataStream(io.BytesIO(data[body:o])))
                            channels[ch.id] = ch
                elif isinstance(r, Channel):
                    channels[r.id] = r
                elif isinstance(r, Message):
                    if (out := message(r.channel_id, r.log_time, r.data)) is not None:
                        yield out
    except BagError:
        raise
    except Exception as e:  # mcap, struct, zlib, zstandard and lz4 all raise their own types on bad bytes
        raise CorruptBagError(f"{bag.mcap_path}: corrupted after {n} messages ({type(e).__name__}: {e})") from None
    st = bag.statistics
    if st is not None and (
        n != st.message_count or any(counts.get(c, 0) != k for c, k in st.channel_message_counts.items())
    ):
        raise CorruptBagError(f"{bag.mcap_path}: corrupted: {n} messages read, the summary counts {st.message_count}")


def _require_messages(bag: _Bag) -> None:
    if bag.statistics is not None and bag.statistics.message_count == 0:
        topics = ", ".join(c.topic for c in bag.channels.values()) or "none"
        raise EmptyBagError(f"{bag.mcap_path}: empty bag: no messages (topics: {topics})")


def _decoder(decoder_for, schema: Schema | None, channel: Channel, where: Path):
    type_name = schema.name if schema else "?"
    if channel.message_encoding != "cdr" or schema is None or schema.encoding != "ros2msg" or not schema.data:
        raise UnknownMessageTypeError(
            f"{where}: unknown message type {type_name!r} on {channel.topic} (message encoding "
            f"{channel.message_encoding!r}, schema encoding {schema.encoding if schema else None!r}); only "
            "ros2msg/cdr messages can be decoded"
        )
    try:
        return decoder_for(channel.message_encoding, schema)
    except Exception as e:  # the ros2msg parser raises several types on a bad definition
        raise UnknownMessageTypeError(
            f"{where}: unknown message type {type_name!r} on {channel.topic}: its definition does not parse ({e})"
        ) from None


def read_messages(
    path: str | os.PathLike, topics: Iterable[str] | None = None, raw: bool = False
) -> Iterator[BagMessage]:
    """Yield (topic, type, log_time_ns, message) for every message of the bag in file order, decoded with
    mcap_ros2 (or the CDR bytes when `raw`). The bag is checked first (structure, metadata, not empty);
    corruption found while streaming raises CorruptBagError at that point."""
    bag = _open(path)
    _require_messages(bag)
    return _decoded(bag, set(topics) if topics is not None else None, raw)


def _decoded(bag: _Bag, wanted: set[str] | None, raw: bool = False) -> Iterator[BagMessage]:
    decoders: dict[int, Any] = {}
    decoder_for = ros2_decoders()
    for ch, schema, log_time, data in _iter_raw(bag, wanted):
        type_name = schema.name if schema else ""
        if raw:
            yield BagMessage(ch.topic, type_name, log_time, bytes(data))
            continue
        if ch.id not in decoders:
            decoders[ch.id] = _decoder(decoder_for, schema, ch, bag.mcap_path)
        try:
            msg = decoders[ch.id](data)
        except Exception as e:  # mcap_ros2 raises struct.error/IndexError/UnicodeError on bad CDR
            raise CorruptBagError(
                f"{bag.mcap_path}: a {type_name} message on {ch.topic} at {log_time} ns does not "
                f"decode ({type(e).__name__}: {e})"
            ) from None
        yield BagMessage(ch.topic, type_name, log_time, msg)
