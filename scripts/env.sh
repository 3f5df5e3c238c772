# Source after scripts/setup.sh: puts the venv first and sets what ROS 2 needs.
_dac_root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
export VIRTUAL_ENV="$_dac_root/.venv"
export PATH="$VIRTUAL_ENV/bin:$PATH"
export AMENT_PREFIX_PATH="$VIRTUAL_ENV${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}"
export RMW_IMPLEMENTATION="${RMW_IMPLEMENTATION:-rmw_fastrtps_cpp}"
# Discovery stays on this host unless asked otherwise (DDS here has no authentication: docs/ros.md, "A run
# across machines"). Set ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET and/or ROS_STATIC_PEERS="host1;host2" before
# sourcing (or give dac-launch discovery:= / peers:=) to reach nodes on other hosts; ROS_STATIC_PEERS is left
# as it is, and the deprecated ROS_LOCALHOST_ONLY (rcl ignores range and peers where it is 1) is dropped.
export ROS_AUTOMATIC_DISCOVERY_RANGE="${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}"
unset ROS_LOCALHOST_ONLY
unset _dac_root
# One OpenMP thread per process unless asked otherwise: the nodes of a run share this machine's cores,
# and several multi-threaded processes on 2 cores spin against each other (seen: 7x slower tests).
export OMP_NUM_THREADS="${OMP_NUM_THREADS:-1}"
