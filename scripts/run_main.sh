#!/usr/bin/env bash
# The main job: DAC trained over ROS 2 (sim, actor and learner nodes as processes over DDS, lockstep),
# on Hopper-v5 by default, with the shipped demonstrations streamed by `ros2 bag play`.
# Usage: bash scripts/run_main.sh [name:=value ...]     e.g. task:=Walker2d-v5 seed:=1 total_steps:=200000
# Runs the set-up first (idempotent); results, checkpoints and logs go to runs/<run_id>/ (printed at the end).
# The demonstrations are bags/<task> (Hopper, HalfCheetah, Walker2d, Ant, Humanoid ship); another task needs
# bag:= or demos:=.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
bash scripts/setup.sh
source scripts/env.sh

task="Hopper-v5"
demo_given=""
for arg in "$@"; do
  case "$arg" in
    task:=*) task="${arg#task:=}" ;;
    bag:=*|demos:=*) demo_given=1 ;;
  esac
done
name="$(echo "${task%-v*}" | tr '[:upper:]' '[:lower:]')"   # Hopper-v5 -> hopper (bags/README.md)

demo_args=()
if [[ -z "$demo_given" ]]; then
  if [[ ! -f "bags/$name/metadata.yaml" ]]; then
    shipped="$(for m in bags/*/metadata.yaml; do basename "$(dirname "$m")"; done | tr '\n' ' ')"
    echo "run_main: no demonstrations for task $task: bags/$name is not shipped (shipped: ${shipped% });" \
         "give bag:=PATH (streamed) or demos:=PATH (read by the learner)" >&2
    exit 2
  fi
  demo_args=("bag:=bags/$name")
fi

# dac-launch, not `ros2 launch dac_ros train`: next to a ROS 2 install the venv's ros2 hands every command to
# the real ros2 (dac_ros/ros/cli.py), whose `ros2 launch` knows nothing of this launcher.
exec dac-launch task:="$task" algorithm:=dac "${demo_args[@]}" "$@"
