"""dac_msgs <-> library dataclasses. Float arrays cross as one buffer copy (array.array <-> numpy), never
element by element; conversion checks nothing (the nodes validate, see dac_ros.ros.checks)."""

from __future__ import annotations

import array
from collections.abc import Callable
from typing import Any

import numpy as np
from builtin_interfaces.msg import Time as TimeMsg
from dac_msgs import msg as dac_msgs
from std_msgs.msg import Header as HeaderMsg

from dac_ros.ros.checks import Counters
from dac_ros.run.evaluation import EpisodeRecord, EvaluationRecord
from dac_ros.run.simloop import ActRequest
from dac_ros.types import NO_HEADER, TRANSITION_WIRE, Header, Transition
from dac_ros.weights import PolicyWeights


def f32(values) -> array.array:
    """A float32 array.array (what the generated setters accept without a per-element check)."""
    return array.array("f", np.ascontiguousarray(values, dtype=np.float32).tobytes())


def f64(values) -> array.array:
    return array.array("d", np.ascontiguousarray(values, dtype=np.float64).tobytes())


def np32(values) -> np.ndarray:
    """A float32 numpy copy of a message's float32[] field (array.array or list)."""
    return np.array(values, dtype=np.float32)


# ---- std_msgs/Header --------------------------------------------------------------------------------
def header_to_msg(h: Header) -> HeaderMsg:
    """std_msgs/Header of `h` (stamp_ns split into builtin_interfaces/Time's sec and nanosec)."""
    sec, nanosec = divmod(int(h.stamp_ns), 10**9)
    return HeaderMsg(stamp=TimeMsg(sec=sec, nanosec=nanosec), frame_id=h.frame_id)


def msg_to_header(m: HeaderMsg) -> Header:
    return Header(int(m.stamp.sec) * 10**9 + int(m.stamp.nanosec), str(m.frame_id))


# ---- Transition -------------------------------------------------------------------------------------
_TO_MSG: dict[str, Callable[[Any], Any]] = {
    "float32[]": f32,
    "uint64": int,
    "int64": int,
    "uint32": int,
    "string": str,
    "float32": float,
    "bool": bool,
    "std_msgs/Header": header_to_msg,
}
_FROM_MSG: dict[str, Callable[[Any], Any]] = {**_TO_MSG, "float32[]": np32, "std_msgs/Header": msg_to_header}


def transition_to_msg(t: Transition) -> dac_msgs.Transition:
    """dac_msgs/Transition of `t`, field by field from the wire table (types.TRANSITION_WIRE)."""
    return dac_msgs.Transition(**{name: _TO_MSG[kind](getattr(t, name)) for name, kind in TRANSITION_WIRE})


def msg_to_transition(m: dac_msgs.Transition) -> Transition:
    """The Transition of `m` (float arrays as float32), field by field from the wire table."""
    return Transition(**{name: _FROM_MSG[kind](getattr(m, name)) for name, kind in TRANSITION_WIRE})


# ---- Observation / Action ---------------------------------------------------------------------------
def request_to_msg(req: ActRequest, actor_id: str, min_policy_version: int = 0) -> dac_msgs.Observation:
    """The Observation of `req`, its header from the request's stamp (the robot's or the sim's time)."""
    return dac_msgs.Observation(
        seq=int(req.seq),
        actor_id=actor_id,
        episode_id=int(req.episode_id),
        step=int(req.step),
        env_step=int(req.env_step),
        min_policy_version=int(min_policy_version),
        evaluation=bool(req.evaluation),
        warmup=bool(req.warmup),
        obs=f32(req.obs),
        header=header_to_msg(req.header),
    )


def msg_to_request(m: dac_msgs.Observation) -> ActRequest:
    return ActRequest(
        m.seq,
        m.episode_id,
        m.step,
        m.env_step,
        bool(m.evaluation),
        bool(m.warmup),
        np32(m.obs),
        msg_to_header(m.header),
    )


def action_msg(obs: dac_msgs.Observation, actor_id: str, action: np.ndarray, policy_version: int) -> dac_msgs.Action:
    """The Action answering `obs` (with its header: the answer says which observation, taken when, it acts on)."""
    return dac_msgs.Action(
        seq=obs.seq,
        actor_id=actor_id,
        episode_id=obs.episode_id,
        policy_version=int(policy_version),
        deterministic=bool(obs.evaluation),
        action=f32(action),
        header=obs.header,
    )


# ---- PolicyWeights ----------------------------------------------------------------------------------
def weights_to_msg(w: PolicyWeights) -> dac_msgs.PolicyWeights:
    return dac_msgs.PolicyWeights(
        version=int(w.version),
        algorithm=w.algorithm,
        task=w.task,
        obs_dim=int(w.obs_dim),
        act_dim=int(w.act_dim),
        layout=w.layout,
        data=f32(w.data),
        update_step=int(w.update_step),
        run_id=w.run_id,
        incarnation=int(w.incarnation),
    )


def msg_to_weights(m: dac_msgs.PolicyWeights) -> PolicyWeights:
    return PolicyWeights(
        m.version,
        m.algorithm,
        m.task,
        m.obs_dim,
        m.act_dim,
        m.layout,
        np32(m.data),
        m.update_step,
        m.run_id,
        m.incarnation,
    )


# ---- results ----------------------------------------------------------------------------------------
def episode_to_msg(e: EpisodeRecord) -> dac_msgs.EpisodeResult:
    return dac_msgs.EpisodeResult(
        actor_id=e.actor_id,
        episode_id=int(e.episode_id),
        env_step=int(e.env_step),
        evaluation=bool(e.evaluation),
        policy_version=int(e.policy_version),
        true_return=float(e.true_return),
        delayed_return=float(e.delayed_return),
        length=int(e.length),
    )


def msg_to_episode(m: dac_msgs.EpisodeResult) -> EpisodeRecord:
    return EpisodeRecord(
        m.actor_id,
        m.episode_id,
        m.env_step,
        bool(m.evaluation),
        m.policy_version,
        m.true_return,
        m.delayed_return,
        m.length,
    )


def evaluation_to_msg(e: EvaluationRecord) -> dac_msgs.EvaluationResult:
    return dac_msgs.EvaluationResult(
        task=e.task,
        algorithm=e.algorithm,
        seed=int(e.seed),
        env_step=int(e.env_step),
        policy_version=int(e.policy_version),
        returns=f64(e.returns),
        mean_return=e.mean_return,
        std_return=e.std_return,
    )


def msg_to_evaluation(m: dac_msgs.EvaluationResult, commit: str = "") -> EvaluationRecord:
    return EvaluationRecord(
        m.task,
        m.algorithm,
        m.seed,
        m.env_step,
        m.policy_version,
        np.array(m.returns, dtype=np.float64).tolist(),
        commit,
    )


# ---- acks and status --------------------------------------------------------------------------------
def ack_msg(
    actor_id: str,
    seq: int,
    env_step: int,
    update_step: int,
    policy_version: int,
    run_id: str = "",
    incarnation: int = 0,
    next_seq: int | None = None,
    durable_seq: int = -1,
    durable_eval_step: int = -1,
    nack: bool = False,
) -> dac_msgs.TrainerAck:
    """The learner's ack of transition `seq` (next_seq: seq + 1 unless given), or with `nack` its position."""
    return dac_msgs.TrainerAck(
        run_id=run_id,
        incarnation=int(incarnation),
        actor_id=actor_id,
        seq=int(max(seq, 0)),
        nack=bool(nack),
        next_seq=int(min(seq + 1, 2**63 - 1) if next_seq is None else next_seq),
        durable_seq=int(durable_seq),
        durable_eval_step=int(durable_eval_step),
        env_step=int(env_step),
        update_step=int(update_step),
        policy_version=int(policy_version),
    )


def status_msg(
    node: str,
    state: str,
    counters: Counters,
    env_step: int = 0,
    update_step: int = 0,
    policy_version: int = 0,
    replay_size: int = 0,
    demo_size: int = 0,
    run_id: str = "",
    incarnation: int = 0,
) -> dac_msgs.Status:
    c = counters
    return dac_msgs.Status(
        node=node,
        run_id=run_id,
        incarnation=int(incarnation),
        state=state,
        env_step=int(env_step),
        update_step=int(update_step),
        policy_version=int(policy_version),
        replay_size=int(replay_size),
        demo_size=int(demo_size),
        received=c.received,
        accepted=c.accepted,
        rejected=c.rejected,
        rejected_shape=c.rejected_shape,
        rejected_nonfinite=c.rejected_nonfinite,
        rejected_task=c.rejected_task,
        duplicates=c.duplicates,
        rejected_peer=c.rejected_peer,
        gaps=c.gaps,
        last_seq=c.last_seq,
        last_error=c.last_error[:1000],
    )


# ---- TransitionBatch (columnar) ---------------------------------------------------------------------
_COLUMN_DTYPE: dict[str, Any] = {
    "uint64": np.uint64,
    "int64": np.int64,
    "uint32": np.uint32,
    "float32": np.float32,
    "bool": np.bool_,
    "float32[]": np.float32,
}
_COLUMN_CODE = {"uint64": "Q", "int64": "q", "uint32": "I", "float32": "f", "float32[]": "f"}
_PY: dict[str, Callable[[Any], Any]] = {"uint64": int, "int64": int, "uint32": int, "float32": float, "bool": bool}


def transitions_to_batch(ms: list[Transition] | list[dac_msgs.Transition]) -> dac_msgs.TransitionBatch:
    """One dac_msgs/TransitionBatch of the transitions of one actor (in seq order; Transition records, as a
    free-running sim's batcher holds them, or Transition messages), column by column from the wire table: a string
    field once (the first one's), a float32[] field its rows one after another, any other field one value per
    row."""
    cols: dict[str, Any] = {}
    for name, kind in TRANSITION_WIRE:
        values = [getattr(m, name) for m in ms]
        if kind == "string":
            cols[name] = values[0] if values else ""
        elif kind == "std_msgs/Header":
            cols[name] = [v if isinstance(v, HeaderMsg) else header_to_msg(v) for v in values]
        elif kind == "bool":
            cols[name] = [bool(v) for v in values]
        elif kind == "float32[]":
            cols[name] = array.array(
                "f", b"".join(v.tobytes() if isinstance(v, array.array) else f32(v).tobytes() for v in values)
            )
        else:
            cols[name] = array.array(_COLUMN_CODE[kind], values)
    return dac_msgs.TransitionBatch(**cols)


class BatchColumns:
    """The columns of a received TransitionBatch as numpy arrays (one buffer view each, no per-row Python):
    `n` rows; `strings[name]`; `cols[name]` of shape (n,) or, for a float32[] field, (n, width), with `ragged` the
    float32[] fields whose length is no multiple of n (their rows are unknown: every row is then invalid);
    `headers[name]` the rows' Headers (NO_HEADER for each row when the column is empty or ragged)."""

    def __init__(self, m: dac_msgs.TransitionBatch):
        self.n = n = len(m.seq)
        self.strings: dict[str, str] = {}
        self.cols: dict[str, np.ndarray] = {}
        self.ragged: list[str] = []
        self.headers: dict[str, list[Header]] = {}
        for name, kind in TRANSITION_WIRE:
            v = getattr(m, name)
            if kind == "string":
                self.strings[name] = v
                continue
            if kind == "std_msgs/Header":
                if len(v) not in (0, n):
                    self.ragged.append(name)
                self.headers[name] = [msg_to_header(h) for h in v] if len(v) == n else [NO_HEADER] * n
                continue
            a = np.asarray(v, dtype=_COLUMN_DTYPE[kind])
            if kind == "float32[]":
                if n and len(a) % n == 0:
                    a = a.reshape(n, len(a) // n)
                else:
                    self.ragged.append(name)
                    a = np.zeros((n, 0), np.float32)
            elif len(a) != n:
                self.ragged.append(name)
                a = np.resize(a, n) if len(a) else np.zeros(n, _COLUMN_DTYPE[kind])
            self.cols[name] = a

    def rows(self) -> list[Transition]:
        """The Transitions, in order (float arrays are views of the batch's columns)."""
        scalars = {name: self.cols[name].tolist() for name, kind in TRANSITION_WIRE if kind in _PY}
        out = []
        for i in range(self.n):
            kw: dict[str, Any] = {}
            for name, kind in TRANSITION_WIRE:
                if kind == "string":
                    kw[name] = self.strings[name]
                elif kind == "std_msgs/Header":
                    kw[name] = self.headers[name][i]
                elif kind == "float32[]":
                    kw[name] = self.cols[name][i]
                else:
                    kw[name] = scalars[name][i]
            out.append(Transition(**kw))
        return out


def batch_to_transitions(m: dac_msgs.TransitionBatch) -> list[Transition]:
    """The Transitions of `m`, in order (float arrays as float32 views of one copy of each column)."""
    return BatchColumns(m).rows()
