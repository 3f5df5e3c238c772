"""The demonstrations of a bag: its dac_msgs/Transition topic (current or legacy definition, decoded by the
flat codec: with the std_msgs/Header, or without it for a bag recorded before it), `read_transitions`
and `read_demonstrations` (D_E, Section 3.2 of the paper)."""

from __future__ import annotations

import os
import struct

from mcap.records import Channel, Schema

from dac_ros.bags.cdr import decode_transition
from dac_ros.bags.errors import (
    BagMetadataError,
    CorruptBagError,
    EmptyBagError,
    UnknownMessageTypeError,
    WrongTaskError,
)
from dac_ros.bags.layout import DEMO_TOPIC, TRANSITION_TYPE
from dac_ros.bags.reader import _Bag, _iter_raw, _open, _require_messages
from dac_ros.bags.schema import transition_definition_problem, transition_has_header
from dac_ros.bags.validate import validate_transitions
from dac_ros.types import Demonstrations, Transition


def _transition_topic(bag: _Bag) -> tuple[Channel, Schema]:
    """The channel the demonstrations are on: /dac/demonstrations, else the only Transition topic."""
    by_topic = {c.topic: c for c in bag.channels.values()}
    if DEMO_TOPIC in by_topic:
        ch = by_topic[DEMO_TOPIC]
    else:
        cands = [c for c in bag.channels.values() if (s := bag.schemas.get(c.schema_id)) and s.name == TRANSITION_TYPE]
        if len(cands) != 1:
            listing = ", ".join(f"{t.name} ({t.type})" for t in (bag.topic(c) for c in bag.channels.values()))
            raise UnknownMessageTypeError(
                f"{bag.mcap_path}: no {DEMO_TOPIC} topic and {len(cands)} topics of type "
                f"{TRANSITION_TYPE} (topics: {listing or 'none'})"
            )
        ch = cands[0]
    schema = bag.schemas.get(ch.schema_id)
    type_name = schema.name if schema else "?"
    if schema is None or type_name != TRANSITION_TYPE or ch.message_encoding != "cdr":
        raise UnknownMessageTypeError(
            f"{bag.mcap_path}: unknown message type {type_name!r} ({ch.message_encoding}) "
            f"on {ch.topic}; demonstrations must be {TRANSITION_TYPE} (cdr)"
        )
    problem = transition_definition_problem(
        schema.data.decode(errors="replace"), schema.encoding, ch.metadata.get("topic_type_hash", "")
    )
    if problem:
        raise UnknownMessageTypeError(
            f"{bag.mcap_path}: the bag's {TRANSITION_TYPE} definition ({schema.encoding}) "
            f"is not the one this dac_ros reads ({problem})"
        )
    return ch, schema


def read_transitions(path: str | os.PathLike, validate: bool = True) -> list[Transition]:
    """Every dac_msgs/Transition of the bag's demonstration topic, in file order, validated (finite values,
    consistent dims, no duplicated sequence numbers) unless `validate` is False."""
    return _transitions(_open(path), validate)


def _transitions(bag: _Bag, validate: bool) -> list[Transition]:
    _require_messages(bag)
    ch, schema = _transition_topic(bag)
    header = transition_has_header(schema.data.decode(errors="replace"), schema.encoding)
    out = []
    for _, _, log_time, data in _iter_raw(bag, {ch.topic}):
        try:
            out.append(decode_transition(data, header))
        except (ValueError, struct.error, UnicodeDecodeError) as e:
            raise CorruptBagError(
                f"{bag.mcap_path}: Transition {len(out)} on {ch.topic} (log time {log_time}) does not decode: {e}"
            ) from None
    if not out:
        raise EmptyBagError(f"{bag.mcap_path}: empty bag: no messages on {ch.topic}")
    if validate:
        validate_transitions(out, str(bag.mcap_path))
    return out


def _task_dims(task: str) -> tuple[int, int]:
    from dac_ros.envs import env_spec

    spec = env_spec(task)
    return spec.obs_dim, spec.act_dim


def read_demonstrations(path: str | os.PathLike, task: str | None = None) -> Demonstrations:
    """D_E from a demonstration bag: its complete trajectories (start at step 0, no gap, end terminated or
    truncated), episode ids renumbered 0.. in order of appearance when several actors recorded.

    With `task`, WrongTaskError unless the transitions are for `task` and have its obs/action dims."""
    bag = _open(path)
    transitions = _transitions(bag, validate=False)
    summary = validate_transitions(transitions, str(bag.mcap_path))
    meta_task = (bag.metadata.get("custom_data") or {}).get("task")
    if meta_task and meta_task != summary.task:
        raise BagMetadataError(f"{bag.path}: custom_data task {meta_task!r} but the transitions are {summary.task!r}")
    if task is not None:
        if summary.task != task:
            raise WrongTaskError(f"{bag.path}: demonstrations of {summary.task!r}, expected {task!r}")
        obs_dim, act_dim = _task_dims(task)
        if (summary.obs_dim, summary.act_dim) != (obs_dim, act_dim):
            raise WrongTaskError(
                f"{bag.path}: obs/action dims {summary.obs_dim}/{summary.act_dim}, {task} has {obs_dim}/{act_dim}"
            )
    complete = summary.complete
    if not complete:
        reasons = "; ".join(f"actor {t.actor_id!r} episode {t.episode_id}: {t.end}" for t in summary.trajectories[:5])
        raise EmptyBagError(f"{bag.path}: no complete demonstration trajectory ({reasons})")
    several_actors = len({t.actor_id for t in complete}) > 1
    kept: list[Transition] = []
    for k, tr in enumerate(complete):
        for i in tr.indices:
            t = transitions[i]
            if several_actors:
                t = Transition(**{**t.__dict__, "episode_id": k})
            kept.append(t)
    return Demonstrations.from_transitions(kept)
