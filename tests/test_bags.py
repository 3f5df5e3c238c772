"""Demonstration bags (dac_ros.bags, docs/bags.md): round trips, interoperability with the independent
`rosbags` reader and writer, every documented bad-bag error, `dac-bag info/play` on bad bags, and
scripts/make_demo_bag.py. No ROS needed (the DDS part is tests/test_bags_dds.py)."""

from __future__ import annotations

import argparse
import dataclasses
import importlib.util
import shutil
import struct
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from dac_ros import bags
from dac_ros.ros import bag_cli
from dac_ros.run.demos import DemonstrationError, load_demonstrations
from dac_ros.types import NO_HEADER, Header, Transition

ROOT = Path(__file__).resolve().parent.parent
TASK = "InvertedPendulum-v5"  # obs 4, action 1
SHIPPED = sorted(p.parent for p in (ROOT / "bags").glob("*/metadata.yaml"))
SHIPPED_LEGACY = "RIHS01_582f69a8b439090309ef689e28ef201c5ae5b548a59f1e23793d6a02f585da79"
"""The definition the shipped bags/*/ were recorded with (`uint64 episode_id`, no header)."""
HUMANOID_TRAJECTORIES = 25  # not the paper's 240: ~1.06 MiB per 1000 steps, 240 would be ~250 MiB (bags/README.md)


def synthetic_transitions(
    lengths=(5, 7, 4), task=TASK, obs_dim=4, act_dim=1, seed=0, actor_id="expert", last_terminated=(True, False, False)
) -> list[Transition]:
    """Episodes of random float32 data, with the float32 values a codec most easily gets wrong."""
    rng = np.random.default_rng(seed)
    special = np.array([-0.0, 1e-45, -1e-45, 3.4028235e38, -3.4028235e38, 1.17549435e-38, 0.1], np.float32)
    out, seq = [], 0
    for ep, length in enumerate(lengths):
        for step in range(length):
            obs = rng.standard_normal(obs_dim).astype(np.float32)
            obs[: min(obs_dim, 2)] = special[rng.integers(0, len(special), min(obs_dim, 2))]
            last = step == length - 1
            terminated = last and last_terminated[ep % len(last_terminated)]
            out.append(
                Transition(
                    seq,
                    actor_id,
                    ep,
                    step,
                    3,
                    task,
                    obs,
                    rng.uniform(-3, 3, act_dim).astype(np.float32),
                    float(np.float32(rng.standard_normal())),
                    float(np.float32(1.0 + step / 7)),
                    rng.standard_normal(obs_dim).astype(np.float32),
                    terminated,
                    last and not terminated,
                    Header(1_700_000_000 * 10**9 + seq * 20_000_000 + 7, "base" if seq % 2 else ""),
                )
            )
            seq += 1
    return out


def fields_of(t: Transition, **changes) -> dict:
    """`t` as the dict of its message's fields mcap_ros2's and rosbags' encoders take (the header nested)."""
    sec, nanosec = divmod(t.header.stamp_ns, 10**9)
    d = {**t.__dict__, "obs": t.obs.tolist(), "action": t.action.tolist(), "next_obs": t.next_obs.tolist()}
    d["header"] = {"stamp": {"sec": sec, "nanosec": nanosec}, "frame_id": t.header.frame_id}
    return {**d, **changes}


def assert_same_transitions(got: list[Transition], want: list[Transition]) -> None:
    """Every field equal; float arrays and float32 scalars bit for bit."""
    assert len(got) == len(want)
    f32 = struct.Struct("<f")
    for g, w in zip(got, want):
        for name in ("seq", "actor_id", "episode_id", "step", "policy_version", "task", "terminated", "truncated"):
            assert getattr(g, name) == getattr(w, name), name
        for name in ("obs", "action", "next_obs"):
            a, b = np.asarray(getattr(g, name)), np.asarray(getattr(w, name))
            assert a.dtype == np.float32 and a.tobytes() == b.astype(np.float32).tobytes(), name
        for name in ("reward", "true_reward"):
            assert f32.pack(getattr(g, name)) == f32.pack(getattr(w, name)), name
        assert g.header == w.header


@pytest.fixture
def demo_bag(tmp_path) -> tuple[Path, list[Transition]]:
    ts = synthetic_transitions()
    path = bags.write_demonstration_bag(tmp_path / "demo", ts, {"expert_seed": 7, "recorder": "tests"})
    return path, ts


def raw_bag(
    path: Path, transitions_bytes: list[bytes], type_name=bags.TRANSITION_TYPE, definition=None, topic=bags.DEMO_TOPIC
) -> Path:
    """A bag of arbitrary CDR payloads (what another party might hand us), bypassing all validation."""
    with bags.BagWriter(path) as w:
        w.add_topic(topic, type_name, [bags.demo_qos(1)], definition=definition)
        for i, data in enumerate(transitions_bytes):
            w.write(topic, data, 1_000_000_000 + i)
    return path


# ---- round trips -----------------------------------------------------------------------------------------


def test_write_read_identical_bit_for_bit(demo_bag):
    path, ts = demo_bag
    assert_same_transitions(bags.read_transitions(path), ts)
    assert_same_transitions(bags.read_transitions(path / "demo_0.mcap"), ts)  # the .mcap file alone
    for (topic, type_name, _log_time, msg), t in zip(bags.read_messages(path), ts):  # mcap_ros2's decoder
        assert (topic, type_name) == (bags.DEMO_TOPIC, bags.TRANSITION_TYPE)
        assert msg.seq == t.seq and np.float32(msg.obs).tobytes() == t.obs.tobytes()


def test_unicode_strings_and_empty_arrays_round_trip(tmp_path):
    ts = synthetic_transitions(lengths=(3,), actor_id="démo-Ω", obs_dim=0, act_dim=2)
    bags.write_demonstration_bag(tmp_path / "u", ts, {})
    assert_same_transitions(bags.read_transitions(tmp_path / "u"), ts)


def mcap_ros2_codec(type_name: str, text: str):
    """mcap_ros2's own encoder and decoder of `type_name`, through its public API only: its Writer into an
    in-memory MCAP (read back raw with mcap's reader) and its DecoderFactory."""
    import io

    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    from mcap_ros2.writer import Writer

    def encode(message) -> bytes:
        buf = io.BytesIO()
        w = Writer(buf)
        w.write_message("/t", w.register_msgdef(type_name, text), message, log_time=0)
        w.finish()
        buf.seek(0)
        ((_, _, record),) = list(make_reader(buf).iter_messages())
        return record.data

    from mcap.records import Schema

    decode = DecoderFactory().decoder_for("cdr", Schema(id=1, name=type_name, encoding="ros2msg", data=text.encode()))
    return encode, decode


def test_codec_is_byte_identical_to_mcap_ros2():
    text = bags.message_definition(bags.TRANSITION_TYPE)  # with std_msgs/Header and builtin_interfaces/Time
    assert bags.msg_fields(text) == bags.TRANSITION_FIELDS and "\nMSG: std_msgs/Header\n" in text
    encode, decode = mcap_ros2_codec(bags.TRANSITION_TYPE, text)
    ts = synthetic_transitions(lengths=(4,), actor_id="", obs_dim=3, act_dim=2) + synthetic_transitions(
        lengths=(2,), actor_id="abcdefg", obs_dim=11, act_dim=3
    )
    ts[1].episode_id, ts[2].episode_id = -1, -(2**63)  # int64: an evaluation episode's -1, the extreme
    for t in ts:
        ours = bags.encode_transition(t)
        theirs = encode(fields_of(t))
        assert ours == theirs
        assert_same_transitions([bags.decode_transition(theirs)], [t])
        m = decode(ours)
        assert np.float32(m.next_obs).tobytes() == t.next_obs.tobytes() and m.truncated == t.truncated
        assert m.episode_id == t.episode_id
        assert (m.header.stamp.sec * 10**9 + m.header.stamp.nanosec, m.header.frame_id) == t.header


def test_encode_message_is_mcap_ros2s_encoder():
    text = bags.message_definition(bags.TRANSITION_TYPE)
    t = synthetic_transitions(lengths=(1,), obs_dim=5, act_dim=2)[0]
    t.episode_id = -1
    assert bags.encode_message(bags.TRANSITION_TYPE, text, fields_of(t)) == bags.encode_transition(t)


def legacy_bag(
    path: Path, transitions_bytes: list[bytes], type_hash: str | None = None, legacy: str = SHIPPED_LEGACY
) -> Path:
    """A bag as an earlier dac_ros wrote it: the legacy Transition definition `legacy` (default the shipped bags'
    `uint64 episode_id`, no header) with its type hash (or `type_hash`) in the channel metadata and metadata.yaml."""
    legacy_hash, text = legacy, bags.LEGACY_TRANSITION_DEFINITIONS[legacy]
    with bags.BagWriter(path) as w:
        w.add_topic(
            bags.DEMO_TOPIC,
            bags.TRANSITION_TYPE,
            [bags.demo_qos(1)],
            definition=text,
            type_hash=legacy_hash if type_hash is None else type_hash,
        )
        for i, data in enumerate(transitions_bytes):
            w.write(bags.DEMO_TOPIC, data, 1_000_000_000 + i)
    return path


def test_decode_rejects_malformed_cdr(demo_bag):
    data = bags.encode_transition(demo_bag[1][0])
    for bad in (data[:20], data[:-1], b"\x00\x00" + data[2:], data[:-1] + b"\x07"):
        with pytest.raises(ValueError):
            bags.decode_transition(bad)


def test_legacy_transition_definition_reads_episode_id_as_int64(tmp_path):
    """Bags written with the shipped bags' definition (`uint64 episode_id`, no header, bags/*/) still read: the
    layout without the header, the 8 bytes read as int64, so a -1 that a uint64 writer stored as 2**64 - 1 reads as
    -1; each Transition has NO_HEADER."""
    text = bags.LEGACY_TRANSITION_DEFINITIONS[SHIPPED_LEGACY]
    no_header = [(t, n) for t, n in bags.TRANSITION_FIELDS if n != "header"]
    assert bags.msg_fields(text) == [("uint64", n) if n == "episode_id" else (t, n) for t, n in no_header]
    assert SHIPPED_LEGACY != bags.type_description_hash(bags.TRANSITION_TYPE)
    ts = synthetic_transitions()
    unstamped = [Transition(**{**t.__dict__, "header": NO_HEADER}) for t in ts]
    old = legacy_bag(tmp_path / "old", [bags.encode_transition(t, header=False) for t in ts])
    assert_same_transitions(bags.read_transitions(old), unstamped)
    assert bags.read_demonstrations(tmp_path / "old", task=TASK).n_trajectories == 3
    one = [bags.encode_transition(ts[0], header=False)]
    assert bags.read_transitions(legacy_bag(tmp_path / "nohash", one, type_hash=""))
    encode_u64, _ = mcap_ros2_codec(bags.TRANSITION_TYPE, text)
    data = encode_u64({k: v for k, v in fields_of(ts[0], episode_id=2**64 - 1).items() if k != "header"})
    (got,) = bags.read_transitions(legacy_bag(tmp_path / "minus1", [data]))
    assert got.episode_id == -1 and got.header == NO_HEADER


def test_both_layouts_read_and_the_schema_says_which(tmp_path):
    """The layout without the header (either legacy definition) and the current one with it, each read by what
    the bag's schema text says; read the other way, a bag's bytes do not decode (one error naming the message)."""
    ts = synthetic_transitions()
    assert len(bags.LEGACY_TRANSITION_DEFINITIONS) == 2
    for legacy, text in bags.LEGACY_TRANSITION_DEFINITIONS.items():
        assert not bags.transition_has_header(text, "ros2msg") and "Header" not in text
        old = legacy_bag(tmp_path / legacy[7:15], [bags.encode_transition(t, header=False) for t in ts], legacy=legacy)
        assert [t.header for t in bags.read_transitions(old)] == [NO_HEADER] * len(ts)
        info = bags.bag_info(old)["demonstrations"]
        assert info["header"] is False and info["stamped"] == 0
    assert bags.transition_has_header(bags.message_definition(bags.TRANSITION_TYPE), "ros2msg")
    new = bags.write_demonstration_bag(tmp_path / "new", ts, {})
    assert [t.header for t in bags.read_transitions(new)] == [t.header for t in ts]
    stamped_as_legacy = legacy_bag(tmp_path / "mixed", [bags.encode_transition(t) for t in ts])
    got = bags.read_transitions(stamped_as_legacy)  # trailing header bytes are not part of the legacy layout
    assert [t.header for t in got] == [NO_HEADER] * len(ts)
    raw = raw_bag(
        tmp_path / "unstamped_as_current",
        [bags.encode_transition(t, header=False) for t in ts],
        definition=bags.message_definition(bags.TRANSITION_TYPE),
    )
    with pytest.raises(bags.CorruptBagError, match="Transition 0 .* does not decode: CDR data of .* ends inside"):
        bags.read_transitions(raw)


def test_shipped_bags_carry_a_known_transition_definition():
    """Each of bags/*/ holds the current definition with its hash, or a legacy one with its hash, verbatim."""
    from mcap.reader import make_reader

    known = {
        bags.type_description_hash(bags.TRANSITION_TYPE): bags.message_definition(bags.TRANSITION_TYPE),
        **bags.LEGACY_TRANSITION_DEFINITIONS,
    }
    for bag in SHIPPED:
        with open(next(bag.glob("*.mcap")), "rb") as f:
            summary = make_reader(f).get_summary()
        (schema,) = summary.schemas.values()
        (channel,) = summary.channels.values()
        assert schema.data.decode() == known[channel.metadata["topic_type_hash"]], bag


def test_read_demonstrations_and_load_demonstrations(demo_bag):
    path, ts = demo_bag
    d = bags.read_demonstrations(path, task=TASK)
    assert len(d) == len(ts) and d.n_trajectories == 3
    assert np.array_equal(d.obs, np.stack([t.obs for t in ts]))
    assert np.array_equal(d.actions, np.stack([t.action for t in ts]))
    assert d.dones.tolist() == [float(t.terminated) for t in ts]
    assert d.returns[1] == pytest.approx(sum(t.true_reward for t in ts if t.episode_id == 1))
    two = load_demonstrations(path, obs_dim=4, act_dim=1, trajectories=2)  # dac_ros.run.demos dispatches here
    assert two.n_trajectories == 2 and len(two) == 12


def test_incomplete_trajectories_are_reported_and_dropped(tmp_path):
    ts = synthetic_transitions(lengths=(5, 6, 4))
    ts = [t for t in ts if not (t.episode_id == 1 and t.step == 2)]  # a lost message
    ts[-1].truncated = ts[-1].terminated = False  # recording stopped mid-episode
    bags.write_demonstration_bag(tmp_path / "inc", ts, {})
    info = bags.bag_info(tmp_path / "inc")["demonstrations"]
    ends = [tr["end"] for tr in info["trajectories"]]
    assert ends[0] == "terminated" and "step 2 missing" in ends[1] and "mid-episode" in ends[2]
    d = bags.read_demonstrations(tmp_path / "inc")
    assert d.n_trajectories == 1 and len(d) == 5


def test_several_actors_get_distinct_trajectory_ids(tmp_path):
    a = synthetic_transitions(lengths=(3, 2), actor_id="actor0")
    b = synthetic_transitions(lengths=(4,), actor_id="actor1", seed=1)
    bags.write_demonstration_bag(tmp_path / "two", a + b, {})
    d = bags.read_demonstrations(tmp_path / "two")
    assert d.n_trajectories == 3 and sorted(d.returns) == [0, 1, 2]


def test_metadata_yaml_is_rosbag2_version_9(demo_bag):
    path, ts = demo_bag
    meta = yaml.safe_load((path / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["version"] == 9 and meta["storage_identifier"] == "mcap" and meta["ros_distro"] == "jazzy"
    assert meta["relative_file_paths"] == ["demo_0.mcap"] and meta["message_count"] == len(ts)
    assert meta["compression_mode"] == "" and meta["files"][0]["message_count"] == len(ts)
    topic = meta["topics_with_message_count"][0]
    assert topic["message_count"] == len(ts)
    assert topic["topic_metadata"]["offered_qos_profiles"][0]["durability"] == "transient_local"
    assert meta["custom_data"]["task"] == TASK and meta["custom_data"]["expert_seed"] == "7"
    assert meta["duration"]["nanoseconds"] == (len(ts) - 1) * 1_000_000


def test_mcap_layout_as_rosbag2_writes_it(demo_bag):
    from mcap.reader import make_reader

    path, ts = demo_bag
    with open(path / "demo_0.mcap", "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        assert reader.get_header().profile == "ros2"
        summary = reader.get_summary()
        (schema,) = summary.schemas.values()
        (channel,) = summary.channels.values()
        assert (schema.name, schema.encoding) == (bags.TRANSITION_TYPE, "ros2msg")
        assert schema.data.decode() == bags.message_definition(bags.TRANSITION_TYPE)
        assert schema.data.decode().startswith((ROOT / "msgs" / "msg" / "Transition.msg").read_text())
        assert channel.message_encoding == "cdr"
        qos = yaml.safe_load(channel.metadata["offered_qos_profiles"])
        assert (qos[0]["reliability"], qos[0]["history"], qos[0]["depth"]) == ("reliable", "keep_last", len(ts))
        assert channel.metadata["topic_type_hash"] == bags.type_description_hash(bags.TRANSITION_TYPE)
        assert channel.metadata["topic_type_hash"].startswith("RIHS01_")
        assert channel.metadata["topic_type_hash"] not in bags.LEGACY_TRANSITION_DEFINITIONS
        assert {ci.compression for ci in summary.chunk_indexes} == {"zstd"}
        (record,) = [m for m in reader.iter_metadata() if m.name == "rosbag2"]
        assert yaml.safe_load(record.metadata["serialized_metadata"])["message_count"] == len(ts)


def test_message_definition_concatenates_dependencies_as_rosbag2():
    # (the ros-jazzy-common-interfaces wheels install these: a missing one is a failed set-up, not a skip)
    header = bags.find_msg_file("std_msgs/msg/Header").read_text()
    stamp = bags.find_msg_file("builtin_interfaces/msg/Time").read_text()
    assert (
        bags.message_definition("std_msgs/msg/Header")
        == header + "\n" + "=" * 80 + "\n" + "MSG: builtin_interfaces/Time\n" + stamp
    )


def test_bag_of_a_nested_type_round_trips_through_both_readers(tmp_path):
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    with bags.BagWriter(tmp_path / "hdr") as w:
        w.add_topic("/header", "std_msgs/msg/Header", [bags.qos_profile()])
        w.write_message("/header", {"stamp": {"sec": 12, "nanosec": 34}, "frame_id": "map"}, 5)
    (m,) = list(bags.read_messages(tmp_path / "hdr"))
    assert (m.message.stamp.sec, m.message.frame_id) == (12, "map")
    store = get_typestore(Stores.ROS2_JAZZY)
    with Reader(tmp_path / "hdr") as r:
        ((conn, _, raw),) = list(r.messages())
        assert store.deserialize_cdr(raw, conn.msgtype).stamp.nanosec == 34
        assert conn.digest == store.hash_rihs01("std_msgs/msg/Header")


# ---- the independent rosbags package ---------------------------------------------------------------------


def rosbags_typestore(definitions: dict[str, str] | None = None):
    """rosbags' Jazzy types plus dac_msgs registered from the .msg text (nothing of dac_ros used); a dac_msgs
    type in `definitions` (type name: .msg text, e.g. what a bag carries) from that text instead."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    texts = {f"dac_msgs/msg/{f.stem}": f.read_text() for f in sorted((ROOT / "msgs" / "msg").glob("*.msg"))}
    texts.update({k: v for k, v in (definitions or {}).items() if k.startswith("dac_msgs/")})
    types = {}
    for name, text in texts.items():
        types.update(get_types_from_msg(text, name))
    store.register(types)
    return store


def test_type_hashes_are_the_ones_rosbags_computes():
    """The current Transition's hash (rosidl's, from the build) and the legacy definitions' stored hashes."""
    assert bags.type_description_hash(bags.TRANSITION_TYPE) == rosbags_typestore().hash_rihs01(bags.TRANSITION_TYPE)
    for legacy_hash, text in bags.LEGACY_TRANSITION_DEFINITIONS.items():
        assert rosbags_typestore({bags.TRANSITION_TYPE: text}).hash_rihs01(bags.TRANSITION_TYPE) == legacy_hash


@pytest.mark.parametrize(
    "bag", ["freshly-written", *SHIPPED], ids=lambda b: str(b if isinstance(b, str) else b.relative_to(ROOT))
)
def test_rosbags_reads_every_message(bag, tmp_path):
    """Always at least the freshly written bag, plus every shipped bags/*/ (none are skipped)."""
    from rosbags.rosbag2 import Reader

    if bag == "freshly-written":
        bag = bags.write_demonstration_bag(tmp_path / "fresh", synthetic_transitions(), {"recorder": "tests"})
    ours = bags.read_transitions(bag)
    decoded = []
    with Reader(bag) as reader:
        store = rosbags_typestore({c.msgtype: c.msgdef.data for c in reader.connections})  # a legacy one as well
        assert reader.message_count == len(ours)
        for conn in reader.connections:
            assert conn.msgdef.format.name == "MSG"
            assert conn.ext.serialization_format == "cdr" and conn.ext.offered_qos_profiles
            assert conn.digest in ("", store.hash_rihs01(conn.msgtype))
        for conn, _timestamp, raw in reader.messages():
            msg = store.deserialize_cdr(raw, conn.msgtype)
            if conn.msgtype == bags.TRANSITION_TYPE:
                decoded.append(msg)
    assert len(decoded) == len(ours)
    for m, t in zip(decoded, ours):
        assert (m.seq, m.actor_id, m.episode_id, m.step, m.task, m.terminated, m.truncated) == (
            t.seq,
            t.actor_id,
            t.episode_id,
            t.step,
            t.task,
            t.terminated,
            t.truncated,
        )
        assert m.obs.tobytes() == t.obs.tobytes() and m.action.tobytes() == t.action.tobytes()
        assert m.next_obs.tobytes() == t.next_obs.tobytes()
        assert np.float32(m.reward) == np.float32(t.reward) and np.float32(m.true_reward) == np.float32(t.true_reward)


def test_reads_a_bag_written_by_rosbags(tmp_path):
    from rosbags.rosbag2 import StoragePlugin, Writer

    store = rosbags_typestore()
    Msg = store.types[bags.TRANSITION_TYPE]
    Header_, Time_ = store.types["std_msgs/msg/Header"], store.types["builtin_interfaces/msg/Time"]
    ts = synthetic_transitions()
    with Writer(tmp_path / "theirs", version=9, storage_plugin=StoragePlugin.MCAP) as w:
        conn = w.add_connection(bags.DEMO_TOPIC, bags.TRANSITION_TYPE, typestore=store)
        for i, t in enumerate(ts):
            sec, nanosec = divmod(t.header.stamp_ns, 10**9)
            header = Header_(stamp=Time_(sec=sec, nanosec=nanosec), frame_id=t.header.frame_id)
            w.write(conn, 1000 + i, store.serialize_cdr(Msg(**{**t.__dict__, "header": header}), bags.TRANSITION_TYPE))
    assert_same_transitions(bags.read_transitions(tmp_path / "theirs"), ts)
    assert bags.bag_info(tmp_path / "theirs")["demonstrations"]["complete_trajectories"] == 3


# ---- info --------------------------------------------------------------------------------------------------


def test_bag_info_and_cli_info(demo_bag, capsys):
    path, ts = demo_bag
    info = bags.bag_info(path)
    assert info["message_count"] == len(ts) and info["duration_ns"] == (len(ts) - 1) * 1_000_000
    assert info["topics"][0]["name"] == bags.DEMO_TOPIC and info["topics"][0]["count"] == len(ts)
    d = info["demonstrations"]
    returns = [sum(t.true_reward for t in ts if t.episode_id == e) for e in range(3)]
    assert [tr["true_return"] for tr in d["trajectories"]] == pytest.approx(returns)
    assert d["mean_return"] == pytest.approx(np.mean(returns)) and d["table1_reference"] == 1000.0
    assert d["difference_pct"] == pytest.approx(100 * (np.mean(returns) - 1000) / 1000)
    assert bag_cli.main(["info", str(path)]) == 0
    out = capsys.readouterr().out
    assert "Topic: /dac/demonstrations | Type: dac_msgs/msg/Transition | Count: 16" in out
    assert "Table 1 reference 1000.0" in out and "expert_seed: 7" in out
    assert (d["header"], d["stamped"], d["frame_ids"]) == (True, 16, ["", "base"])
    assert "Stamps:          1700000000.000000007 .. 1700000000.300000007 (0.300 s; 16 of 16 stamped; " in out
    assert bag_cli.main(["info", str(SHIPPED[0])]) == 0  # recorded before the header
    out = capsys.readouterr().out
    assert "Stamps:          none (recorded before dac_msgs/Transition carried a std_msgs/Header)" in out


# ---- bad bags: each raises its documented error; info and play exit 1 with the message ---------------------


def _truncated(tmp_path, demo):
    f = demo / "demo_0.mcap"
    f.write_bytes(f.read_bytes()[: f.stat().st_size // 2])
    return demo


def _corrupted(tmp_path, demo):
    f = demo / "demo_0.mcap"
    data = bytearray(f.read_bytes())
    data[len(data) // 3 : len(data) // 3 + 8] = b"\xa5" * 8  # inside the zstd chunk
    f.write_bytes(bytes(data))
    return demo


def _yaml_missing(tmp_path, demo):
    (demo / "metadata.yaml").unlink()
    return demo


def _yaml_inconsistent(tmp_path, demo):
    f = demo / "metadata.yaml"
    f.write_text(f.read_text().replace("message_count: 16", "message_count: 17", 1))
    return demo


def _yaml_wrong_file(tmp_path, demo):
    f = demo / "metadata.yaml"
    f.write_text(f.read_text().replace("- demo_0.mcap", "- other_0.mcap", 1))
    return demo


def _yaml_garbage(tmp_path, demo):
    (demo / "metadata.yaml").write_text("rosbag2_bagfile_information: [unclosed\n")
    return demo


def _empty(tmp_path, demo):
    with bags.BagWriter(tmp_path / "empty") as w:
        w.add_topic(bags.DEMO_TOPIC, bags.TRANSITION_TYPE, [bags.demo_qos(1)])
    return tmp_path / "empty"


def _unknown_type(tmp_path, demo):
    return raw_bag(tmp_path / "other", [b"\x00\x01\x00\x00\x05\x00\x00\x00"], "my_msgs/msg/Other", "int32 x\n")


def _old_definition(tmp_path, demo):
    text = (ROOT / "msgs" / "msg" / "Transition.msg").read_text().replace("float32 true_reward", "# removed")
    return raw_bag(tmp_path / "old", [bags.encode_transition(t) for t in demo_bag_transitions()], definition=text)


def _legacy_other_hash(tmp_path, demo):
    return legacy_bag(
        tmp_path / "legacyhash",
        [bags.encode_transition(t, header=False) for t in demo_bag_transitions()],
        type_hash="RIHS01_" + "0" * 64,
    )


def _legacy_changed(tmp_path, demo):
    text = bags.LEGACY_TRANSITION_DEFINITIONS[SHIPPED_LEGACY]
    return raw_bag(
        tmp_path / "legacychanged",
        [bags.encode_transition(t, header=False) for t in demo_bag_transitions()],
        definition=text.replace("uint32 step", "uint64 step"),
    )


def _nan(tmp_path, demo):
    ts = demo_bag_transitions()
    ts[5].next_obs[2] = np.nan
    return raw_bag(tmp_path / "nan", [bags.encode_transition(t) for t in ts])


def _inf_reward(tmp_path, demo):
    ts = demo_bag_transitions()
    ts[3].reward = float("inf")
    return raw_bag(tmp_path / "inf", [bags.encode_transition(t) for t in ts])


def _duplicate_seq(tmp_path, demo):
    ts = demo_bag_transitions()
    ts[4].seq = ts[3].seq
    return raw_bag(tmp_path / "dup", [bags.encode_transition(t) for t in ts])


def _bad_cdr(tmp_path, demo):
    data = [bags.encode_transition(t) for t in demo_bag_transitions()]
    data[2] = data[2][:30]
    return raw_bag(tmp_path / "cdr", data)


def demo_bag_transitions():
    return synthetic_transitions()


BAD_BAGS = {  # name: (make, error class, words the message must contain)
    "missing path": (lambda tmp, demo: tmp / "nowhere", bags.BagNotFoundError, "no such bag"),
    "empty bag": (_empty, bags.EmptyBagError, "empty bag: no messages"),
    "truncated mcap": (_truncated, bags.CorruptBagError, "truncated"),
    "corrupted mcap": (_corrupted, bags.CorruptBagError, "corrupted"),
    "undecodable CDR": (_bad_cdr, bags.CorruptBagError, "does not decode"),
    "metadata.yaml missing": (_yaml_missing, bags.BagMetadataError, "metadata.yaml: missing"),
    "metadata.yaml inconsistent": (_yaml_inconsistent, bags.BagMetadataError, "inconsistent"),
    "metadata.yaml lists another file": (_yaml_wrong_file, bags.BagNotFoundError, "does not exist"),
    "metadata.yaml not YAML": (_yaml_garbage, bags.BagMetadataError, "not valid YAML"),
    "unknown message type": (_unknown_type, bags.UnknownMessageTypeError, "unknown message type 'my_msgs/msg/Other'"),
    "other Transition definition": (_old_definition, bags.UnknownMessageTypeError, "this dac_ros reads"),
    "legacy definition, other hash": (_legacy_other_hash, bags.UnknownMessageTypeError, "but its type hash is"),
    "changed legacy definition": (
        _legacy_changed,
        bags.UnknownMessageTypeError,
        "extra: uint64 episode_id, uint64 step",
    ),
    "NaN in a demo": (_nan, bags.NonFiniteDemoError, "next_obs[2] is nan"),
    "Inf in a demo": (_inf_reward, bags.NonFiniteDemoError, "reward is inf"),
    "duplicated seq": (_duplicate_seq, bags.MalformedDemoError, "duplicated sequence number 3"),
}


@pytest.mark.parametrize("name", list(BAD_BAGS))
def test_bad_bag_raises_documented_error(name, demo_bag, tmp_path, capsys):
    make, error, words = BAD_BAGS[name]
    path = make(tmp_path, demo_bag[0])
    with pytest.raises(error, match=None) as e:
        bags.read_demonstrations(path)
    message = str(e.value)
    assert words in message and str(path.name) in message, message
    assert isinstance(e.value, DemonstrationError) and isinstance(e.value, ValueError)
    with pytest.raises(error):
        bags.bag_info(path)
    with pytest.raises(DemonstrationError):
        load_demonstrations(path)
    assert bag_cli.main(["info", str(path)]) == 1
    assert words in capsys.readouterr().err
    assert bag_cli.main(["play", str(path), "--rate", "0"]) == 1  # refused before any ROS is started
    assert words in capsys.readouterr().err
    doc = (ROOT / "docs" / "bags.md").read_text()
    assert f"`{error.__name__}`" in doc, f"{error.__name__} is not documented in docs/bags.md"


def test_demonstrations_of_another_task(demo_bag, tmp_path, capsys):
    path, ts = demo_bag
    with pytest.raises(bags.WrongTaskError, match="demonstrations of 'InvertedPendulum-v5', expected 'Hopper-v5'"):
        bags.read_demonstrations(path, task="Hopper-v5")
    for t in ts:
        t.task = "Hopper-v5"  # right name, wrong dimensions (Hopper has 11/3)
    bags.write_demonstration_bag(tmp_path / "hop", ts, {})
    with pytest.raises(bags.WrongTaskError, match="obs/action dims 4/1, Hopper-v5 has 11/3"):
        bags.read_demonstrations(tmp_path / "hop", task="Hopper-v5")
    with pytest.raises(DemonstrationError, match="observations have 4 dims, the task has 11"):
        load_demonstrations(tmp_path / "hop", obs_dim=11, act_dim=3)
    assert bag_cli.main(["info", str(path), "--task", "Hopper-v5"]) == 1
    assert bag_cli.main(["play", str(path), "--task", "Hopper-v5"]) == 1
    assert "expected 'Hopper-v5'" in capsys.readouterr().err
    assert "`WrongTaskError`" in (ROOT / "docs" / "bags.md").read_text()


def test_writer_refuses_bad_demonstrations(tmp_path):
    ts = synthetic_transitions()
    ts[2].obs[0] = np.inf
    with pytest.raises(bags.NonFiniteDemoError):
        bags.write_demonstration_bag(tmp_path / "x", ts, {})
    with pytest.raises(bags.WrongTaskError):
        bags.write_demonstration_bag(tmp_path / "y", synthetic_transitions(), {"task": "Hopper-v5"})
    with pytest.raises(bags.EmptyBagError):
        bags.write_demonstration_bag(tmp_path / "z", [], {})
    assert not any(tmp_path.iterdir())
    bags.write_demonstration_bag(tmp_path / "ok", synthetic_transitions(), {})
    with pytest.raises(FileExistsError):
        bags.write_demonstration_bag(tmp_path / "ok", synthetic_transitions(), {})


def test_console_script_info_exits_nonzero_on_a_bad_bag(demo_bag, tmp_path):
    path = _truncated(tmp_path, demo_bag[0])
    exe = Path(sys.executable).with_name("dac-bag")
    r = subprocess.run([str(exe), "info", str(path)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 1 and "truncated" in r.stderr and "demo_0.mcap" in r.stderr, r.stderr


# ---- play pacing without DDS -------------------------------------------------------------------------------


class _FakePublisher:
    def __init__(self):
        self.sent = []

    def publish(self, data):
        self.sent.append((time.monotonic(), data))


def test_play_pacing_rate_and_start_offset(tmp_path):
    ts = synthetic_transitions(lengths=(10,))
    bags.write_demonstration_bag(tmp_path / "p", ts, {}, step_period_ns=40_000_000)  # 0.36 s long
    info = bags.bag_info(tmp_path / "p")
    stop = bag_cli._Stop()
    for rate, offset, expect_n, min_s in ((0, 0.0, 10, 0.0), (2.0, 0.0, 10, 0.17), (1.0, 0.2, 5, 0.15)):
        pub = _FakePublisher()
        a = argparse.Namespace(bag=str(tmp_path / "p"), rate=rate)
        published, n_demos, last = bag_cli._play_once(
            a,
            {bags.DEMO_TOPIC: bags.TRANSITION_TYPE},
            {bags.DEMO_TOPIC: pub},
            info["start_ns"] + int(offset * 1e9),
            stop,
        )
        assert published == n_demos == len(pub.sent) == expect_n and last == 9
        assert [bags.decode_transition(d).seq for _, d in pub.sent] == list(range(10 - expect_n, 10))
        assert pub.sent[-1][0] - pub.sent[0][0] >= min_s
    stop.event.set()  # a stop request ends a pass at once
    assert (
        bag_cli._play_once(
            argparse.Namespace(bag=str(tmp_path / "p"), rate=0),
            {bags.DEMO_TOPIC: "x"},
            {bags.DEMO_TOPIC: _FakePublisher()},
            0,
            stop,
        )[0]
        == 0
    )


# ---- scripts/make_demo_bag.py ------------------------------------------------------------------------------


def _make_demo_bag_module():
    spec = importlib.util.spec_from_file_location("make_demo_bag", ROOT / "scripts" / "make_demo_bag.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def expert_checkpoint(tmp_path_factory):
    """An (untrained) SAC TrainingCore checkpoint, as dac_ros.experiments.experts saves the chosen expert."""
    from dac_ros.config import config_for
    from dac_ros.envs import env_spec
    from dac_ros.run.core import TrainingCore

    core = TrainingCore(env_spec(TASK), "sac", seed=11, algo_config=config_for("sac", TASK, {"hidden": (16, 16)}))
    path = tmp_path_factory.mktemp("expert") / "best"
    core.save(path)
    return path, core


def test_make_demo_bag_from_an_expert_checkpoint(expert_checkpoint, tmp_path, capsys):
    from dac_ros.run.actor import PolicyActor

    ckpt, core = expert_checkpoint
    script = _make_demo_bag_module()
    out = tmp_path / "ip_expert"
    assert (
        script.main(
            [
                "--task",
                TASK,
                "--checkpoint",
                str(ckpt),
                "--trajectories",
                "4",
                "--seed",
                "3",
                "--reward-delay",
                "3",
                "--deterministic",
                "--out",
                str(out),
                "--quiet",
            ]
        )
        == 0
    )
    assert "Demonstrations:" in capsys.readouterr().out
    ts = bags.read_transitions(out)
    info = bags.bag_info(out)
    meta = info["custom_data"]
    assert meta["expert_checkpoint"] == str(ckpt) and meta["expert_seed"] == "11" and meta["rollout_seed"] == "3"
    assert meta["checkpoint_step"] == "0" and meta["commit"] and meta["reward_delay"] == "3"
    assert meta["policy"].startswith("deterministic") and info["demonstrations"]["complete_trajectories"] == 4
    returns = yaml.safe_load(meta["expert_returns"])
    assert returns == pytest.approx([tr["true_return"] for tr in info["demonstrations"]["trajectories"]], abs=1e-4)
    assert info["duration_ns"] == (len(ts) - 1) * 40_000_000  # InvertedPendulum's dt = 0.04 s
    # the checkpoint's own policy (through the one TrainingCore) chose every recorded action
    actor = PolicyActor(core.spec)
    actor.load_weights(core.weights())
    for t in ts:
        assert np.array_equal(actor.act(t.obs, deterministic=True), t.action)
        assert t.policy_version == 1 and t.actor_id == "expert"
    # delayed reward: paid every 3 steps and on the last step, summing the dense rewards of its window
    for ep in range(4):
        ep_ts = [t for t in ts if t.episode_id == ep]
        assert ep_ts[-1].terminated or ep_ts[-1].truncated
        assert sum(t.reward for t in ep_ts) == pytest.approx(sum(t.true_reward for t in ep_ts))
        assert all(t.reward == 0 for t in ep_ts[:-1] if (t.step + 1) % 3)


def test_make_demo_bag_stochastic_expert_is_reproducible(expert_checkpoint, tmp_path):
    script = _make_demo_bag_module()
    runs = []
    for name in ("a", "b"):
        assert (
            script.main(
                [
                    "--task",
                    TASK,
                    "--checkpoint",
                    str(expert_checkpoint[0]),
                    "--trajectories",
                    "3",
                    "--seed",
                    "4",
                    "--out",
                    str(tmp_path / name),
                    "--quiet",
                ]
            )
            == 0
        )
        runs.append(bags.read_transitions(tmp_path / name))
    assert_same_transitions(runs[1], runs[0])
    assert bags.bag_info(tmp_path / "a")["custom_data"]["policy"].startswith("stochastic")
    _, core = expert_checkpoint
    from dac_ros.run.actor import PolicyActor

    policy_mean = PolicyActor(core.spec)
    policy_mean.load_weights(core.weights())
    mean = [policy_mean.act(t.obs, deterministic=True) for t in runs[0]]
    assert not all(np.allclose(m, t.action) for m, t in zip(mean, runs[0]))  # actions were sampled


def test_exported_policy_only_expert_records_the_same_bag(expert_checkpoint, tmp_path):
    from dac_ros.experiments.experts import export_policy
    from dac_ros.run.checkpoint import CheckpointError

    ckpt, _ = expert_checkpoint
    slim = tmp_path / "shipped" / "best"
    export_policy(ckpt, slim)
    names = set(__import__("safetensors").safe_open(str(slim / "tensors.safetensors"), "pt").keys())
    assert names and all(n.startswith("module.policy.") for n in names)  # no replay, no optimiser state
    assert (slim / "tensors.safetensors").stat().st_size < (ckpt / "tensors.safetensors").stat().st_size / 5
    script = _make_demo_bag_module()
    for name, src in (("full", ckpt), ("slim", slim)):
        assert (
            script.main(
                [
                    "--task",
                    TASK,
                    "--checkpoint",
                    str(src),
                    "--trajectories",
                    "2",
                    "--seed",
                    "5",
                    "--out",
                    str(tmp_path / name),
                    "--quiet",
                ]
            )
            == 0
        )
    assert_same_transitions(bags.read_transitions(tmp_path / "slim"), bags.read_transitions(tmp_path / "full"))
    with pytest.raises(CheckpointError, match="not a TrainingCore checkpoint"):
        export_policy(tmp_path / "nothing", tmp_path / "out")


def test_make_demo_bag_random_policy_and_errors(tmp_path, capsys):
    script = _make_demo_bag_module()
    out = tmp_path / "rand"
    assert script.main(["--task", TASK, "--random", "--trajectories", "2", "--out", str(out), "--quiet"]) == 0
    assert bags.read_demonstrations(out, task=TASK).n_trajectories == 2
    assert script.main(["--task", TASK, "--random", "--trajectories", "2", "--out", str(out), "--quiet"]) == 1
    assert "exists" in capsys.readouterr().err
    assert script.main(["--task", "Hopper-v5", "--checkpoint", str(tmp_path), "--out", str(tmp_path / "h")]) == 1
    assert "not a TrainingCore checkpoint" in capsys.readouterr().err


def test_make_demo_bag_rejects_an_expert_of_another_task(expert_checkpoint, tmp_path, capsys):
    script = _make_demo_bag_module()
    assert (
        script.main(
            [
                "--task",
                "Pendulum-v1",
                "--checkpoint",
                str(expert_checkpoint[0]),
                "--out",
                str(tmp_path / "p"),
                "--quiet",
            ]
        )
        == 1
    )
    assert "an expert for 'InvertedPendulum-v5', not 'Pendulum-v1'" in capsys.readouterr().err


def test_make_demo_bag_from_a_live_recording(tmp_path):
    """A recording of /dac/transitions (cut mid-episode at both ends) becomes a demonstration bag."""
    ts = synthetic_transitions(lengths=(6, 5, 8, 4))
    recorded = [t for t in ts if not (t.episode_id == 0 and t.step < 2)]  # the recorder joined late
    recorded[-1].terminated = recorded[-1].truncated = False  # and stopped mid-episode
    rec = raw_bag(tmp_path / "rec", [bags.encode_transition(t) for t in recorded], topic="/dac/transitions")
    script = _make_demo_bag_module()
    out = tmp_path / "demo"
    assert (
        script.main(["--task", TASK, "--from-recording", str(rec), "--trajectories", "2", "--out", str(out), "--quiet"])
        == 0
    )
    info = bags.bag_info(out)
    assert info["topics"][0]["name"] == bags.DEMO_TOPIC
    assert [tr["episode_id"] for tr in info["demonstrations"]["trajectories"]] == [1, 2]
    assert_same_transitions(bags.read_transitions(out), [t for t in ts if t.episode_id in (1, 2)])
    assert yaml.safe_load(info["custom_data"]["source_custom_data"]) == {}
    assert (
        script.main(
            [
                "--task",
                TASK,
                "--from-recording",
                str(rec),
                "--trajectories",
                "3",
                "--out",
                str(tmp_path / "x"),
                "--quiet",
            ]
        )
        == 1
    )


def test_shipped_bags_fit_the_size_budget():
    total = sum(f.stat().st_size for f in (ROOT / "bags").rglob("*") if f.is_file())
    assert total < 60 * 2**20, f"bags/ holds {total / 2**20:.1f} MiB (budget 60 MiB)"
    for bag in SHIPPED:
        bags.read_demonstrations(bag, task=bags.bag_info(bag)["demonstrations"]["task"])


@pytest.mark.parametrize("bag", SHIPPED, ids=lambda b: b.name)
def test_shipped_bag_meets_table1_and_names_its_expert(bag):
    """issue: 25 trajectories (Humanoid: the count in bags/README.md), mean within 10% of Table 1, the
    expert's return, seed and commit in the metadata, and its policy in bags/experts/ to regenerate it."""
    info = bags.bag_info(bag)
    d, meta = info["demonstrations"], info["custom_data"]
    expected = {"Humanoid-v5": HUMANOID_TRAJECTORIES}.get(d["task"], 25)
    assert d["complete_trajectories"] == expected
    assert abs(d["mean_return"] - d["table1_reference"]) <= 0.1 * d["table1_reference"], d["mean_return"]
    assert meta["expert_seed"] and meta["expert_commit"] and meta["checkpoint_step"] and meta["commit"]
    assert (ROOT / meta["expert_checkpoint"] / "tensors.safetensors").is_file()


def test_bag_writer_refuses_to_overwrite(tmp_path):
    """BagWriter refuses to overwrite a non-empty directory unless asked."""
    (tmp_path / "d").mkdir()
    (tmp_path / "d" / "x").write_text("keep")
    with pytest.raises(FileExistsError):
        bags.BagWriter(tmp_path / "d")
    assert (tmp_path / "d" / "x").read_text() == "keep"
    w = bags.BagWriter(tmp_path / "d", overwrite=True)
    w.close()
    shutil.rmtree(tmp_path / "d")


def test_play_re_encodes_a_legacy_bags_transitions_once_for_every_pass_of_loop(tmp_path, monkeypatch):
    """`dac-bag play --loop` of a bag without the header: the first pass re-encodes each Transition in today's
    layout, later passes publish the same bytes without decoding again."""
    from types import SimpleNamespace

    from dac_ros.ros import bag_cli

    ts = synthetic_transitions(lengths=(4, 3), obs_dim=3, act_dim=2)
    bag = legacy_bag(tmp_path / "old", [bags.encode_transition(t, header=False) for t in ts])
    decoded = []
    decode = bags.decode_transition
    monkeypatch.setattr(bags, "decode_transition", lambda data, **kw: decoded.append(1) or decode(data, **kw))
    sent: list[bytes] = []
    publishers = {bags.DEMO_TOPIC: SimpleNamespace(publish=sent.append)}
    cache: dict[int, bytes] = {}
    args = SimpleNamespace(bag=str(bag), rate=0.0)
    for _ in range(2):
        out = bag_cli._play_once(args, {bags.DEMO_TOPIC: bags.TRANSITION_TYPE}, publishers, 0, bag_cli._Stop(), cache)
        assert out == (len(ts), len(ts), ts[-1].seq)
    assert len(decoded) == len(ts) and len(cache) == len(ts)  # decoded on the first pass only
    assert sent[: len(ts)] == sent[len(ts) :]
    # today's layout, with the empty header the legacy bag's transitions get
    want = [dataclasses.replace(t, header=NO_HEADER) for t in ts]
    assert_same_transitions([decode(b) for b in sent[: len(ts)]], want)
