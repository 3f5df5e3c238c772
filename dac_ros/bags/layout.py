"""Names and constants of the rosbag2 layout the bags follow (docs/bags.md, "Layout")."""

from __future__ import annotations

DEMO_TOPIC = "/dac/demonstrations"
"""Topic of the demonstration transitions (ARCHITECTURE.md)."""
TRANSITION_TYPE = "dac_msgs/msg/Transition"
METADATA_VERSION = 9
"""rosbag2 metadata version written (ROS 2 Jazzy)."""
ROS_DISTRO = "jazzy"
MCAP_MAGIC = b"\x89MCAP0\r\n"
