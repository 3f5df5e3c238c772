"""Live and offline visualisation of a training run in Rerun (https://rerun.io), rerun-sdk 0.41.

One run is one Rerun recording: every process of the run (launcher, learner, sim, actors, bag
recorder, or the single in-process trainer) creates a `RunLogger` with the same `run_id`, which becomes
the recording id under application id "dac_ros". Each logs what it owns under its own entity root:

    /learner/...      losses, augmented reward, support, discriminator, throughput (learner node)
    /sim/...          delayed reward stream, training episodes, the robot in 3D (sim node)
    /evaluation/...   evaluation rounds and the evaluation robot (sim node / evaluator)
    /actor/...        actor statistics              /bag/...  recorder statistics
    /<node>/log       text messages of that node

Timelines: `env_step`, `update_step` (learner data), `sim_frame` (robot frames; evaluation episodes
run at a frozen env_step) and `wall_time`. Sinks (one parameter): `rrd` (default: each process
writes runs/<run_id>/rerun/<node>.rrd; `rerun runs/<run_id>/rerun/*.rrd` opens them as one
recording), `serve` (gRPC server + web viewer; later nodes of the run connect to it), `viewer` (spawn
the native viewer when a display exists), `connect` (to a running viewer/server), `none`; `serve`
and `viewer` may be combined with `+rrd`.

Logging is rate limited and batched so that it does not slow training measurably: learner statistics
are averaged over `learner_every` updates (one device sync per window), scalars and robot frames are
buffered and sent as columns every `flush_s` seconds, the robot is drawn for every step of the first
`robot_eval_episodes` evaluation episodes of a round and of one training episode in
`robot_train_every`. See docs/rerun.md. This package does not import rclpy (nor torch at import).

Modules: `sinks` (sink names, run ids, part files, opening a recording), `stream` (times and buffered
scalar columns), `learner_stats` (windows of learner statistics), `geometry` (MuJoCo geoms and robot
frames), `blueprint` (the layout), `logger` (RunLogger, make_logger), `rrd` (reading recordings back).
"""

from dac_ros.viz.blueprint import SERIES_COLORS, make_blueprint, send_layout
from dac_ros.viz.geometry import Robots, geom_primitive
from dac_ros.viz.learner_stats import STAT_PATHS, LearnerStats
from dac_ros.viz.logger import ENV_DIR, ENV_RUN_ID, ENV_SINK, RunLogger, make_logger
from dac_ros.viz.rrd import LoadedRecording, Rows, View, load_blueprint, load_rrd
from dac_ros.viz.sinks import (
    APPLICATION_ID,
    DEFAULT_GRPC_PORT,
    DEFAULT_WEB_PORT,
    NODE_ROOTS,
    SINKS,
    grpc_url,
    has_display,
    new_run_id,
    next_part,
    parse_sink,
    web_viewer_url,
)

__all__ = [
    "APPLICATION_ID",
    "DEFAULT_GRPC_PORT",
    "DEFAULT_WEB_PORT",
    "ENV_DIR",
    "ENV_RUN_ID",
    "ENV_SINK",
    "NODE_ROOTS",
    "SERIES_COLORS",
    "SINKS",
    "STAT_PATHS",
    "LearnerStats",
    "LoadedRecording",
    "Robots",
    "Rows",
    "RunLogger",
    "View",
    "geom_primitive",
    "grpc_url",
    "has_display",
    "load_blueprint",
    "load_rrd",
    "make_blueprint",
    "make_logger",
    "new_run_id",
    "next_part",
    "parse_sink",
    "send_layout",
    "web_viewer_url",
]
