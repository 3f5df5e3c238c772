"""Every topic name and QoS profile of the system, in one place (see docs/ros.md for the protocol)."""

from __future__ import annotations

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

OBSERVATION = "/dac/observation"
"""sim -> actor: dac_msgs/Observation, the state to act in."""
ACTION = "/dac/action"
"""actor -> sim: dac_msgs/Action, the answer to one Observation (same seq)."""
TRANSITIONS = "/dac/transitions"
"""sim -> learner: dac_msgs/Transition, one training environment step (lockstep sims, the robot bridge; a
free-running sim publishes here too, each transition once more, only while a reader of this topic is matched that
does not read TRANSITION_BATCHES, e.g. `ros2 bag record /dac/transitions`: recordings stay as they were)."""
TRANSITION_BATCHES = "/dac/transition_batches"
"""free-running sim -> learner: dac_msgs/TransitionBatch, up to dac_ros.link.BATCH_SIZE transitions of one actor
per message (docs/ros.md, "Batched transport")."""
DEMONSTRATIONS = "/dac/demonstrations"
"""bag player (or any publisher) -> learner: dac_msgs/Transition, the demonstration set D_E."""
POLICY = "/dac/policy"
"""learner -> actors: dac_msgs/PolicyWeights, versioned; latched so late or restarted actors get the latest."""
TRAINER_ACK = "/dac/trainer_ack"
"""learner -> sim (lockstep): dac_msgs/TrainerAck, transition seq consumed and its K updates done."""
EPISODES = "/dac/episodes"
"""sim -> anyone: dac_msgs/EpisodeResult per finished episode (training and evaluation)."""
EVALUATIONS = "/dac/evaluations"
"""sim -> learner and anyone: dac_msgs/EvaluationResult per evaluation round (Section 5.1)."""
STATUS = "/dac/status"
"""every node -> anyone: dac_msgs/Status, health and counters; latched (each node's latest)."""
PROGRESS = "/dac/progress"
"""learner -> anyone (the launcher's progress line): std_msgs/String, one JSON object, `RunSession.progress()`
(the phase, its detail such as the support fit's epoch and loss, steps, rates, the time left over the phases
ahead: dac_ros/run/phases.py) with `node` and `state`; at each phase event and every status period, latched."""

PAIR_SEED_STRIDE = 15_485_863
"""Pair i of a fleet seeds its training environment and its actor with `seed + i * PAIR_SEED_STRIDE` (a large
odd prime, the millionth; unlike 1_000_003 and 2_000_003 it is no offset PolicyActor adds to its seed), so pairs
of runs with seeds below it never share a stream; pair 0 keeps `seed`."""
PAIR_TOPICS = (OBSERVATION, ACTION)
"""The topics each sim/actor pair of a fleet has to itself (pair i > 0: `/dac/pair<i>/...`); every other topic
is shared by the run and its messages carry the actor id."""


def pair_topic(topic: str, pair: int) -> str:
    """`topic` for sim/actor pair `pair`: unchanged for pair 0, `/dac/pair<i>/<name>` for the others."""
    if pair == 0 or topic not in PAIR_TOPICS:
        return topic
    return f"/dac/pair{pair}/{topic.rsplit('/', 1)[1]}"


def pair_actor_id(pair: int, actor_id: str = "actor0") -> str:
    """The actor id of pair `pair`: `actor_id` as given, except the default `actor0` on pair i > 0 becomes
    `actor<i>`."""
    return f"actor{pair}" if pair and actor_id == "actor0" else actor_id


def pair_seed(seed: int, pair: int) -> int:
    """The seed of pair `pair`'s training environment and actor (`seed` for pair 0)."""
    return seed + pair * PAIR_SEED_STRIDE


DEMOS_DONE_STATE = "done"
"""Status.state of the demonstration end marker (the bag player's: Status.demo_size = transitions sent)."""
DEMOS_DONE_NODE = "bag_player"
"""Default Status.node of the demonstration end marker (`dac-bag play --node-name`)."""
LEARNER_DEMOS_STATE = "demonstrations"
"""Learner Status.state while it collects its demonstration set (a lockstep sim holds its ack timeout)."""
FINISHING_STATE = "finishing"
"""Sim Status.state once the learner's step budget is reached: it takes no more steps and ends when the
learner's Status says done (a fleet's pairs end together)."""


def _qos(
    depth: int,
    durability: DurabilityPolicy = DurabilityPolicy.VOLATILE,
    history: HistoryPolicy = HistoryPolicy.KEEP_LAST,
) -> QoSProfile:
    return QoSProfile(history=history, depth=depth, reliability=ReliabilityPolicy.RELIABLE, durability=durability)


STEP_QOS = _qos(10)
"""Observation, Action: reliable, volatile, keep last 10 (one message in flight per actor;
the sim re-sends after a timeout)."""
TRANSITIONS_QOS = _qos(1000)
"""Transitions: reliable, volatile, keep last 1000 (absorbs a free-running learner's bursts; what still
overflows shows up as a seq gap, which the learner nacks)."""
ACK_QOS = _qos(1000)
"""/dac/trainer_ack: every sim of a fleet reads every pair's acks; a deep history keeps a busy sim from
losing its own ack behind the others' (it would re-send after ack_timeout and stall)."""
TRANSITION_BATCHES_QOS = _qos(100)
"""Transition batches: reliable, volatile, keep last 100 (up to 3200 transitions: more than the 1000 single ones
TRANSITIONS_QOS keeps; an overflow shows up as a seq gap, which the learner nacks)."""
DEMONSTRATIONS_QOS = _qos(0, DurabilityPolicy.TRANSIENT_LOCAL, HistoryPolicy.KEEP_ALL)
"""Demonstrations: reliable + transient_local (as `dac-bag play` offers them, keeping the whole bag), keep
all: a learner that starts after the player still receives the whole set."""
POLICY_QOS = _qos(1, DurabilityPolicy.TRANSIENT_LOCAL)
"""Policy weights: reliable + transient_local + keep last 1: a late or restarted actor gets the latest."""
POLICY_SUB_QOS = _qos(10, DurabilityPolicy.TRANSIENT_LOCAL)
"""Policy weights (subscribers): keep last 10, as one history serves every writer of the topic: a forged or
stray message arriving with the learner's must not push the learner's out before it is read."""
RESULTS_QOS = _qos(100)
"""EpisodeResult and EvaluationResult: reliable, volatile, keep last 100."""
STATUS_QOS = _qos(1, DurabilityPolicy.TRANSIENT_LOCAL)
"""Status (publishers): reliable + transient_local + keep last 1, each node's latest status latched."""
STATUS_SUB_QOS = _qos(100, DurabilityPolicy.TRANSIENT_LOCAL)
"""Status (subscribers): the latched latest of every node, and room for several nodes' updates."""
PROGRESS_QOS = _qos(50, DurabilityPolicy.TRANSIENT_LOCAL)
"""Progress: reliable + transient_local + keep last 50, so a reader keeps up with a fit's epochs and a late one
gets the latest."""

QOS: dict[str, QoSProfile] = {
    OBSERVATION: STEP_QOS,
    ACTION: STEP_QOS,
    TRAINER_ACK: ACK_QOS,
    TRANSITIONS: TRANSITIONS_QOS,
    TRANSITION_BATCHES: TRANSITION_BATCHES_QOS,
    DEMONSTRATIONS: DEMONSTRATIONS_QOS,
    POLICY: POLICY_SUB_QOS,
    EPISODES: RESULTS_QOS,
    EVALUATIONS: RESULTS_QOS,
    STATUS: STATUS_SUB_QOS,
    PROGRESS: PROGRESS_QOS,
}
"""The QoS a subscriber (e.g. `ros2 topic echo`) should request on each topic."""

TYPES: dict[str, str] = {
    OBSERVATION: "dac_msgs/msg/Observation",
    ACTION: "dac_msgs/msg/Action",
    TRANSITIONS: "dac_msgs/msg/Transition",
    TRANSITION_BATCHES: "dac_msgs/msg/TransitionBatch",
    DEMONSTRATIONS: "dac_msgs/msg/Transition",
    POLICY: "dac_msgs/msg/PolicyWeights",
    TRAINER_ACK: "dac_msgs/msg/TrainerAck",
    EPISODES: "dac_msgs/msg/EpisodeResult",
    EVALUATIONS: "dac_msgs/msg/EvaluationResult",
    STATUS: "dac_msgs/msg/Status",
    PROGRESS: "std_msgs/msg/String",
}
"""The message type carried on each topic."""
