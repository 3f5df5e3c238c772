"""Every topic name and QoS profile of the system, in one place (see docs/ros.md for the protocol)."""

from __future__ import annotations

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

OBSERVATION = "/dac/observation"
"""sim -> actor: dac_msgs/Observation, the state to act in."""
ACTION = "/dac/action"
"""actor -> sim: dac_msgs/Action, the answer to one Observation (same seq)."""
TRANSITIONS = "/dac/transitions"
"""sim -> learner: dac_msgs/Transition, one training environment step."""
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

DEMOS_DONE_STATE = "done"
"""Status.state of the demonstration end marker (the bag player's: Status.demo_size = transitions sent)."""
DEMOS_DONE_NODE = "bag_player"
"""Default Status.node of the demonstration end marker (`dac-bag play --node-name`)."""
LEARNER_DEMOS_STATE = "demonstrations"
"""Learner Status.state while it collects its demonstration set (a lockstep sim holds its ack timeout)."""


def _qos(depth: int, durability: DurabilityPolicy = DurabilityPolicy.VOLATILE,
         history: HistoryPolicy = HistoryPolicy.KEEP_LAST) -> QoSProfile:
    return QoSProfile(history=history, depth=depth, reliability=ReliabilityPolicy.RELIABLE, durability=durability)


STEP_QOS = _qos(10)
"""Observation, Action, TrainerAck: reliable, volatile, keep last 10 (one message in flight per actor;
the sim re-sends after a timeout)."""
TRANSITIONS_QOS = _qos(1000)
"""Transitions: reliable, volatile, keep last 1000 (absorbs a free-running learner's bursts; what still
overflows shows up as a seq gap)."""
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

QOS: dict[str, QoSProfile] = {
    OBSERVATION: STEP_QOS, ACTION: STEP_QOS, TRAINER_ACK: STEP_QOS, TRANSITIONS: TRANSITIONS_QOS,
    DEMONSTRATIONS: DEMONSTRATIONS_QOS, POLICY: POLICY_SUB_QOS, EPISODES: RESULTS_QOS, EVALUATIONS: RESULTS_QOS,
    STATUS: STATUS_SUB_QOS,
}
"""The QoS a subscriber (e.g. `ros2 topic echo`) should request on each topic."""

TYPES: dict[str, str] = {
    OBSERVATION: "dac_msgs/msg/Observation", ACTION: "dac_msgs/msg/Action", TRANSITIONS: "dac_msgs/msg/Transition",
    DEMONSTRATIONS: "dac_msgs/msg/Transition", POLICY: "dac_msgs/msg/PolicyWeights",
    TRAINER_ACK: "dac_msgs/msg/TrainerAck", EPISODES: "dac_msgs/msg/EpisodeResult",
    EVALUATIONS: "dac_msgs/msg/EvaluationResult", STATUS: "dac_msgs/msg/Status",
}
"""The message type carried on each topic."""
