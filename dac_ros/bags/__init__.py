"""Demonstrations as rosbag2 MCAP bags, written and read without ROS (no rclpy import).

A bag is a directory in the rosbag2 layout (what `ros2 bag record -s mcap` of ROS 2 Jazzy writes):

    <bag>/metadata.yaml     rosbag2_bagfile_information, metadata version 9 (custom_data: our metadata)
    <bag>/<bag>_0.mcap      MCAP, profile `ros2`: `ros2msg` schemas (the .msg text with its dependencies
                            concatenated as rosbag2 does), `cdr` messages, chunk compression (zstd),
                            channel metadata `offered_qos_profiles` (YAML string) and `topic_type_hash`,
                            and a `rosbag2` metadata record holding the serialized metadata.yaml.

Demonstrations D_E (Section 3.2 of the paper) are `dac_msgs/msg/Transition` messages on
`/dac/demonstrations`, one per expert step, with the delayed `reward` the learner may use and the
dense `true_reward` for reporting. docs/bags.md describes the layout, the metadata and every error.

API: `write_demonstration_bag`, `BagWriter` (incremental, used by the recorder), `read_messages`,
`read_transitions`, `read_demonstrations`, `bag_info`. Every unusable bag raises a `BagError` subclass
whose message names the file and what is wrong.

One module per concern, every public name re-exported here: `errors`, `layout` (topic, type and rosbag2
constants), `schema` (message definitions, type hashes, the Transition definitions read), `qos`, `cdr`
(the Transition codec; mcap_ros2 for other types), `validate`, `writer`, `reader` (MCAP structure and
streaming), `transitions` (the demonstration topic, D_E), `info`. Nothing here imports dac_ros.run.demos.
"""

from __future__ import annotations

from dac_ros.bags.cdr import decode_transition, encode_message, encode_transition, transition_seq
from dac_ros.bags.errors import (
    BagError,
    BagMetadataError,
    BagNotFoundError,
    CorruptBagError,
    DemonstrationError,
    EmptyBagError,
    MalformedDemoError,
    NonFiniteDemoError,
    UnknownMessageTypeError,
    WrongTaskError,
)
from dac_ros.bags.info import bag_info, format_info, table1_reference
from dac_ros.bags.layout import DEMO_TOPIC, MCAP_MAGIC, METADATA_VERSION, ROS_DISTRO, TRANSITION_TYPE
from dac_ros.bags.qos import INFINITE_DURATION, demo_qos, dump_qos_profiles, parse_qos_profiles, qos_profile
from dac_ros.bags.reader import BagMessage, TopicInfo, read_messages
from dac_ros.bags.schema import (
    LEGACY_TRANSITION_DEFINITIONS,
    TRANSITION_FIELDS,
    find_msg_file,
    message_definition,
    msg_fields,
    transition_definition_problem,
    transition_has_header,
    type_description_hash,
)
from dac_ros.bags.transitions import read_demonstrations, read_transitions
from dac_ros.bags.validate import DemoSummary, Trajectory, validate_transitions
from dac_ros.bags.writer import BagWriter, write_demonstration_bag

__all__ = [
    "BagError",
    "BagMessage",
    "BagMetadataError",
    "BagNotFoundError",
    "BagWriter",
    "CorruptBagError",
    "DEMO_TOPIC",
    "DemoSummary",
    "DemonstrationError",
    "EmptyBagError",
    "INFINITE_DURATION",
    "LEGACY_TRANSITION_DEFINITIONS",
    "MCAP_MAGIC",
    "METADATA_VERSION",
    "MalformedDemoError",
    "NonFiniteDemoError",
    "ROS_DISTRO",
    "TRANSITION_FIELDS",
    "TRANSITION_TYPE",
    "TopicInfo",
    "Trajectory",
    "UnknownMessageTypeError",
    "WrongTaskError",
    "bag_info",
    "decode_transition",
    "demo_qos",
    "dump_qos_profiles",
    "encode_message",
    "encode_transition",
    "find_msg_file",
    "format_info",
    "message_definition",
    "msg_fields",
    "parse_qos_profiles",
    "qos_profile",
    "read_demonstrations",
    "read_messages",
    "read_transitions",
    "table1_reference",
    "transition_definition_problem",
    "transition_has_header",
    "transition_seq",
    "type_description_hash",
    "validate_transitions",
    "write_demonstration_bag",
]
