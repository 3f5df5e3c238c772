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
`robot_train_every`. See docs/rerun.md. This module does not import rclpy (nor torch at import).
"""

from __future__ import annotations

import atexit
import math
import os
import socket
import sys
import threading
import time
import uuid
import weakref
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any
from urllib.parse import quote

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from dac_ros.evaluation import EpisodeRecord, EvaluationRecord

APPLICATION_ID = "dac_ros"
SINKS = ("rrd", "serve", "viewer", "connect", "none")
DEFAULT_GRPC_PORT = 9876
DEFAULT_WEB_PORT = 9090
NODE_ROOTS = ("learner", "sim", "actor", "evaluation", "bag")

# learner statistics (keys of Algorithm.update()) -> entity path under /learner
STAT_PATHS: dict[str, str] = {
    "loss/discriminator": "learner/loss/discriminator",
    "loss/policy": "learner/loss/policy",
    "loss/v": "learner/loss/v",
    "loss/q": "learner/loss/q",
    "kl_reward": "learner/reward/augmented",
    "support/replay": "learner/support/replay",
    "support/demo": "learner/support/demo",
    "discriminator/accuracy": "learner/discriminator/accuracy",
    "log_ratio": "learner/discriminator/log_ratio",
    "q_mean": "learner/value/q_mean",
    "alpha": "learner/policy/entropy_coef",
    "entropy": "learner/policy/entropy",
}

_COLORS = {
    "learner/loss/q": (230, 85, 13), "learner/loss/v": (49, 130, 189), "learner/loss/policy": (117, 107, 177),
    "learner/loss/discriminator": (49, 163, 84), "learner/support/replay": (49, 130, 189),
    "learner/support/demo": (230, 85, 13), "learner/discriminator/accuracy": (49, 163, 84),
    "learner/reward/augmented": (214, 39, 40), "evaluation/return/mean": (31, 119, 180),
    "evaluation/return/upper": (158, 202, 225), "evaluation/return/lower": (158, 202, 225),
    "sim/episode/true_return": (31, 119, 180), "sim/episode/delayed_return": (255, 127, 14),
    "sim/reward/delayed": (255, 127, 14),
}


def new_run_id() -> str:
    """A fresh run id: UTC time plus 6 random hex digits, e.g. 20261213-083512-1a2b3c."""
    return time.strftime("%Y%m%d-%H%M%S", time.gmtime()) + "-" + uuid.uuid4().hex[:6]


def next_part(folder: Path, node: str) -> Path:
    """<node>.rrd, or <node>.1.rrd, <node>.2.rrd, ... when a resumed run finds earlier parts: nothing a
    previous launch wrote is overwritten, and `rerun <folder>/*.rrd` still opens every part as one run."""
    path, k = folder / f"{node}.rrd", 0
    while path.exists():
        k += 1
        path = folder / f"{node}.{k}.rrd"
    return path


def parse_sink(sink: str) -> tuple[str, bool]:
    """'serve+rrd' -> ('serve', True); 'rrd' -> ('rrd', True); 'none' -> ('none', False)."""
    parts = [p.strip().lower() for p in str(sink).replace(",", "+").split("+") if p.strip()]
    if not parts or any(p not in SINKS for p in parts) or len(set(parts)) != len(parts):
        raise ValueError(f"rerun sink {sink!r}: expected one of {', '.join(SINKS)} (or 'serve+rrd', 'viewer+rrd')")
    live = [p for p in parts if p not in ("rrd", "none")]
    if len(live) > 1 or ("none" in parts and len(parts) > 1):
        raise ValueError(f"rerun sink {sink!r}: at most one of serve/viewer/connect, plus optionally rrd")
    if "none" in parts:
        return "none", False
    return (live[0] if live else "rrd"), "rrd" in parts


def has_display() -> bool:
    """Whether a native viewer window can open here."""
    if sys.platform in ("darwin", "win32"):
        return True
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def _port_in_use(port: int, host: str = "127.0.0.1") -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.settimeout(0.2)
        return s.connect_ex((host, port)) == 0


def grpc_url(host: str, port: int) -> str:
    """The 0.41 gRPC proxy URL: rerun+http://HOST:PORT/proxy."""
    return f"rerun+http://{host}:{port}/proxy"


def web_viewer_url(web_host: str, web_port: int, grpc: str) -> str:
    """The URL that opens the served web viewer connected to the gRPC server `grpc`."""
    return f"http://{web_host}:{web_port}/?url={quote(grpc, safe='')}"


def _is_tensor(v: Any) -> bool:
    return hasattr(v, "detach") and hasattr(v, "dim")


def _to_floats(values: Sequence[Any]) -> list[float]:
    """Python floats of scalars that may be torch tensors; one device sync for all tensors."""
    tensors = [i for i, v in enumerate(values) if _is_tensor(v)]
    out = [float("nan")] * len(values)
    if tensors:
        import torch

        stacked = torch.stack([values[i].detach().reshape(()).float() for i in tensors]).cpu().tolist()
        for i, x in zip(tensors, stacked):
            out[i] = float(x)
    for i, v in enumerate(values):
        if not _is_tensor(v):
            out[i] = float(v)
    return out


class _Window:
    """Running sums of named scalars (python floats or tensors), averaged on flush."""

    def __init__(self):
        self.values: dict[str, list[Any]] = {}
        self.n = 0

    def add(self, stats: Mapping[str, Any]) -> None:
        for k, v in stats.items():
            self.values.setdefault(k, []).append(v)
        self.n += 1

    def means(self) -> dict[str, float]:
        """Means over the window (one device sync), and reset."""
        keys = list(self.values)
        lists = [self.values[k] for k in keys]
        self.values, self.n = {}, 0
        if lists and len({len(v) for v in lists}) == 1 and all(_is_tensor(v) for vals in lists for v in vals):
            import torch

            try:  # the common case: every key every update, 0-d tensors on one device -> one stack, one sync
                stacked = torch.stack([v for vals in lists for v in vals]).detach().float()
                return dict(zip(keys, stacked.view(len(lists), -1).mean(1).cpu().tolist()))
            except (RuntimeError, TypeError):
                pass
        flat: list[Any] = []
        for vals in lists:
            if all(_is_tensor(v) for v in vals):
                import torch

                flat.append(torch.stack([v.detach().reshape(()).float() for v in vals]).mean())
            else:
                flat.append(float(np.mean(_to_floats(vals))))
        return dict(zip(keys, _to_floats(flat)))


# ---------------------------------------------------------------------------------------------
# MuJoCo geoms as Rerun primitives
# ---------------------------------------------------------------------------------------------
# mjtGeom: plane, hfield, sphere, capsule, ellipsoid, cylinder, box, mesh
_GEOM_PLANE, _GEOM_HFIELD, _GEOM_SPHERE, _GEOM_CAPSULE, _GEOM_ELLIPSOID, _GEOM_CYLINDER, _GEOM_BOX, _GEOM_MESH = (
    range(8))
_DEFAULT_RGBA = (0.5, 0.5, 0.5, 1.0)


def _geom_rgba(model, i: int) -> np.ndarray:
    """MuJoCo's rule: the material's colour unless the geom sets its own (non-default) rgba."""
    rgba = np.asarray(model.geom_rgba[i], dtype=np.float64)
    mat = int(model.geom_matid[i])
    if mat >= 0 and np.allclose(rgba, _DEFAULT_RGBA):
        rgba = np.asarray(model.mat_rgba[mat], dtype=np.float64)
    return np.clip(np.round(rgba * 255), 0, 255).astype(np.uint8)


def geom_primitive(model, i: int, plane_extent: float = 5.0):
    """The Rerun archetype drawing geom `i` in its own frame, or None for geoms not drawn (hfield, sdf)."""
    gtype, size = int(model.geom_type[i]), np.asarray(model.geom_size[i], dtype=np.float32)
    color = [_geom_rgba(model, i)]
    if gtype == _GEOM_PLANE:
        hx = float(size[0]) if size[0] > 0 else plane_extent
        hy = float(size[1]) if size[1] > 0 else plane_extent
        hx, hy = min(hx, plane_extent), min(hy, plane_extent)
        return rr.Boxes3D(half_sizes=[[hx, hy, 0.002]], centers=[[0, 0, -0.002]], colors=color, fill_mode="solid")
    if gtype == _GEOM_SPHERE:
        return rr.Ellipsoids3D(half_sizes=[[size[0]] * 3], colors=color, fill_mode="solid")
    if gtype == _GEOM_CAPSULE:
        return rr.Capsules3D(lengths=[2 * size[1]], radii=[size[0]], translations=[[0, 0, -size[1]]], colors=color,
                             fill_mode="solid")
    if gtype == _GEOM_ELLIPSOID:
        return rr.Ellipsoids3D(half_sizes=[size[:3]], colors=color, fill_mode="solid")
    if gtype == _GEOM_CYLINDER:
        return rr.Cylinders3D(lengths=[2 * size[1]], radii=[size[0]], colors=color, fill_mode="solid")
    if gtype == _GEOM_BOX:
        return rr.Boxes3D(half_sizes=[size[:3]], colors=color, fill_mode="solid")
    if gtype == _GEOM_MESH:
        m = int(model.geom_dataid[i])
        if m < 0:
            return None
        v0, nv = int(model.mesh_vertadr[m]), int(model.mesh_vertnum[m])
        f0, nf = int(model.mesh_faceadr[m]), int(model.mesh_facenum[m])
        return rr.Mesh3D(vertex_positions=np.asarray(model.mesh_vert[v0:v0 + nv]),
                         triangle_indices=np.asarray(model.mesh_face[f0:f0 + nf]), albedo_factor=color[0])
    return None


def _geom_names(model) -> list[str]:
    import mujoco

    names, seen = [], set()
    for i in range(model.ngeom):
        name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, i) or f"geom_{i}"
        name = rr.escape_entity_path_part(name)
        if name in seen:
            name = f"{name}_{i}"
        seen.add(name)
        names.append(name)
    return names


@dataclass
class _RobotTrack:
    """Static description and buffered frames of one drawn robot entity."""

    geoms: list[int]
    paths: list[str]
    frames_xpos: list[np.ndarray] = field(default_factory=list)
    frames_xmat: list[np.ndarray] = field(default_factory=list)
    env_steps: list[int] = field(default_factory=list)
    sim_frames: list[int] = field(default_factory=list)
    wall: list[float] = field(default_factory=list)
    root_pos: list[np.ndarray] = field(default_factory=list)
    root_body: int = 1


# ---------------------------------------------------------------------------------------------
# The logger
# ---------------------------------------------------------------------------------------------
class RunLogger:
    """One node's view of the run's Rerun recording. All methods are cheap no-ops for sink 'none'.

    Args:
        run_id: the run (= Rerun recording id); all processes of a run pass the same one.
        node: this process's name (learner, sim, actor0, evaluator, bag, launcher, trainer, ...):
            names the .rrd part file and the /<node>/log text entity.
        sink: 'rrd' | 'serve' | 'viewer' | 'connect' | 'none', or 'serve+rrd' / 'viewer+rrd' /
            'connect+rrd'.
        path: the .rrd file (default <out_dir>/<run_id>/rerun/<node>.rrd).
        out_dir: root of run directories (default 'runs').
        learner_every: learner statistics are averaged and logged every this many updates.
        robot_train_every: draw every step of one training episode in this many (0: never).
        robot_eval_episodes: draw every step of this many evaluation episodes per round (0: all).
        flush_s: buffered scalars (learner windows, delayed reward, episodes) and robot frames are sent
            as columns at least this often (seconds; default 5.0 for an .rrd alone, 1.0 when someone
            watches live). Fewer, larger chunks keep the .rrd small (a chunk costs ~1.5 KB of metadata).
        grpc_port, web_port, bind: where `serve` listens (0.0.0.0: reachable from other machines);
            `viewer` spawns/uses the native viewer on grpc_port.
        connect: URL for sink 'connect' (default rerun+http://127.0.0.1:<grpc_port>/proxy).
        blueprint: send the layout (default: only nodes 'learner', 'trainer', 'launcher').
        quiet: do not print where the data goes.
    """

    def __init__(self, run_id: str, node: str, sink: str = "rrd", path: str | os.PathLike | None = None, *,
                 out_dir: str | os.PathLike = "runs", learner_every: int = 100, robot_train_every: int = 20,
                 robot_eval_episodes: int = 1, flush_s: float | None = None,
                 grpc_port: int = DEFAULT_GRPC_PORT, web_port: int = DEFAULT_WEB_PORT, bind: str = "0.0.0.0",
                 connect: str | None = None, blueprint: bool | None = None, plane_extent: float = 5.0,
                 quiet: bool = False):
        if not run_id:
            raise ValueError("RunLogger needs a run_id (the launcher passes one to every node)")
        if not node or "/" in node:
            raise ValueError(f"RunLogger node name {node!r} must be non-empty and contain no '/'")
        if learner_every < 1 or robot_train_every < 0 or robot_eval_episodes < 0:
            raise ValueError("learner_every must be >= 1, robot_train_every and robot_eval_episodes >= 0")
        self.run_id, self.node = str(run_id), str(node)
        self.mode, self.save_rrd = parse_sink(sink)
        self.sink = sink
        self.learner_every = int(learner_every)
        self.robot_train_every, self.robot_eval_episodes = int(robot_train_every), int(robot_eval_episodes)
        self.plane_extent = float(plane_extent)
        self.grpc_port, self.web_port, self.bind = int(grpc_port), int(web_port), bind
        self.enabled = self.mode != "none"
        self.rrd_path: Path | None = None
        self.grpc_url: str | None = None
        self.web_url: str | None = None
        self.messages: list[str] = []  # what was printed about where the data goes
        self.quiet = quiet
        self.demo_support: float | None = None
        self._lock = threading.RLock()
        self._window = _Window()
        self._window_last: tuple[int, int, int, int] | None = None
        self._window_rate: float | None = None
        self._rate_t0 = time.perf_counter()
        self._rate_u0: int | None = None
        # scalars are buffered per (entity, timelines) and sent as columns: one rr.log costs 50-600 us here
        self._scalars: dict[tuple[str, tuple[str, ...]], list[tuple[tuple[int, ...], float, float]]] = {}
        self._times: dict[str, Any] = {}
        self._wall = 0.0
        self._robots: dict[str, _RobotTrack] = {}
        self._sim_frame = 0
        self._eval_drawn: tuple[int, int] = (-1, 0)  # (env_step of the round, eval episodes started)
        self._warned: set[str] = set()
        self._closed = False
        self._last_flush = time.perf_counter()
        self.flush_s = 2.0
        self.rec: rr.RecordingStream | None = None
        if not self.enabled:
            return

        if self.mode == "viewer" and not has_display():
            self._say("rerun: no display for the native viewer (DISPLAY/WAYLAND_DISPLAY unset); writing an .rrd "
                      "instead (rerun:=serve watches from another machine)")
            self.mode, self.save_rrd = "rrd", True
        # An .rrd alone needs no low latency: fewer, larger chunks (5 s instead of 200 ms) keep the file small.
        self.flush_s = float(flush_s if flush_s is not None else (5.0 if self.mode == "rrd" else 1.0))
        batcher = rr.ChunkBatcherConfig(flush_tick=max(self.flush_s, 0.2)) if self.mode == "rrd" else None
        self.rec = rr.RecordingStream(APPLICATION_ID, recording_id=self.run_id, batcher_config=batcher)
        sinks: list[Any] = []
        if self.save_rrd or self.mode == "rrd":
            self.rrd_path = Path(path) if path else next_part(Path(out_dir) / self.run_id / "rerun", self.node)
            self.rrd_path.parent.mkdir(parents=True, exist_ok=True)
            sinks.append(rr.FileSink(str(self.rrd_path)))
        if self.mode == "serve":
            sinks.append(self._serve_sink())
        elif self.mode == "viewer":
            self.grpc_url = grpc_url("127.0.0.1", self.grpc_port)
            if not _port_in_use(self.grpc_port):
                self.rec.spawn(port=self.grpc_port, connect=False)  # another node may have started it
            sinks.append(rr.GrpcSink(self.grpc_url))
        elif self.mode == "connect":
            self.grpc_url = connect or grpc_url("127.0.0.1", self.grpc_port)
            sinks.append(rr.GrpcSink(self.grpc_url))
        self.rec.set_sinks(*sinks)
        if self.rrd_path is not None:
            self._say(f"rerun: {self.node} writes {self.rrd_path}; open the run with: {self.open_command()}")
        if blueprint is None:
            blueprint = self.node in ("learner", "trainer", "launcher")
        if blueprint:  # layout, series styles and the recording's name: sent once, by one process
            self.rec.send_recording_name(self.run_id)
            self.rec.send_blueprint(make_blueprint())
            self._static_styles()
        _LIVE.add(self)

    # ---- sinks ---------------------------------------------------------------------------------
    def _serve_sink(self):
        """Host the gRPC server and the web viewer, or join the run's server when a node already hosts it."""
        local = grpc_url("127.0.0.1", self.grpc_port)
        if _port_in_use(self.grpc_port):
            self.grpc_url = local
            self._say(f"rerun: {self.node} joins the run's Rerun server at {local}")
            return rr.GrpcSink(local)
        self.grpc_url = local
        sink = rr.GrpcServerSink(bind_ip=self.bind, port=self.grpc_port,
                                 cors_allow_origin=[f"http://*:{self.web_port}", f"https://*:{self.web_port}"])
        rr.serve_web_viewer(web_port=self.web_port, open_browser=False, connect_to=local)
        self.web_url = web_viewer_url("localhost", self.web_port, local)
        host = socket.gethostname()
        remote = grpc_url(host, self.grpc_port)
        self._say(f"rerun: serving run {self.run_id}\n"
                  f"  web viewer (this machine):   {self.web_url}\n"
                  f"  web viewer (other machines): {web_viewer_url(host, self.web_port, remote)}\n"
                  f"  native viewer:               rerun --connect {remote}"
                  + ("" if self.bind != "127.0.0.1" else "  (bound to 127.0.0.1: use an SSH tunnel)"))
        return sink

    def _say(self, msg: str) -> None:
        self.messages.append(msg)
        if not self.quiet:
            print(msg, file=sys.stderr, flush=True)

    def open_command(self) -> str:
        """The line that opens every part file of this run: rerun runs/<run_id>/rerun/*.rrd."""
        if self.rrd_path is None:
            return f"rerun {grpc_url('127.0.0.1', self.grpc_port)}"
        return f"rerun {self.rrd_path.parent}/*.rrd"

    def _static_styles(self) -> None:
        rec = self.rec
        for path, color in _COLORS.items():
            rec.log(path, rr.SeriesLines(colors=[color], names=[path.rsplit("/", 1)[-1]]), static=True)
        rec.log("evaluation/returns", rr.SeriesPoints(markers="circle", marker_sizes=3.0), static=True)

    # ---- time ----------------------------------------------------------------------------------
    def _set_times(self, env_step: int | None = None, update_step: int | None = None,
                   sim_frame: int | None = None) -> None:
        """The times of what is logged next (buffered scalars and direct rec.log calls alike)."""
        self._times = {k: int(v) for k, v in (("env_step", env_step), ("update_step", update_step),
                                               ("sim_frame", sim_frame)) if v is not None}
        self._wall = time.time()
        rec = self.rec
        rec.reset_time()  # timelines are stateful per stream: drop those of the previous call
        for k, v in self._times.items():
            rec.set_time(k, sequence=v)
        rec.set_time("wall_time", timestamp=self._wall)

    def _scalar(self, path: str, value: float) -> None:
        key = (path, tuple(self._times))
        self._scalars.setdefault(key, []).append((tuple(self._times.values()), self._wall, float(value)))

    def _flush_scalars(self) -> None:
        buf, self._scalars = self._scalars, {}
        for (path, timelines), rows in buf.items():
            idx = [rr.TimeColumn(name, sequence=np.array([r[0][i] for r in rows], dtype=np.int64))
                   for i, name in enumerate(timelines)]
            idx.append(rr.TimeColumn("wall_time", timestamp=np.array([r[1] for r in rows])))
            self.rec.send_columns(path, indexes=idx, columns=rr.Scalars.columns(scalars=np.array([r[2] for r in rows])))

    def _warn_once(self, key: str, text: str) -> None:
        if key not in self._warned:  # at the times of the data that caused it (no _set_times here)
            self._warned.add(key)
            self.rec.log(f"{self.node}/log", rr.TextLog(str(text), level="WARN"))

    # ---- learner -------------------------------------------------------------------------------
    def log_learner(self, update_step: int, env_step: int, stats: Mapping[str, Any] | None, replay_size: int = 0,
                    policy_version: int = 0, updates_per_s: float | None = None) -> None:
        """One update's statistics (scalar tensors or floats); averaged and logged every `learner_every`
        updates, at the window's last update_step/env_step. Converts tensors once per window."""
        if not self.enabled or stats is None:
            return
        with self._lock:
            if self._rate_u0 is None:  # updates/s is measured from the first update on
                self._rate_u0, self._rate_t0 = int(update_step), time.perf_counter()
            self._window.add(stats)
            self._window_last = (int(update_step), int(env_step), int(replay_size), int(policy_version))
            self._window_rate = updates_per_s
            if self._window.n >= self.learner_every:
                self._flush_learner()
                if self._due():
                    self._flush_buffers()

    def _flush_learner(self) -> None:
        if self._window.n == 0 or self._window_last is None:
            return
        update_step, env_step, replay_size, policy_version = self._window_last
        means = self._window.means()
        now = time.perf_counter()
        rate = self._window_rate
        if rate is None and self._rate_u0 is not None and now > self._rate_t0:
            rate = (update_step - self._rate_u0) / (now - self._rate_t0)
        self._rate_t0, self._rate_u0 = now, update_step
        self._set_times(env_step=env_step, update_step=update_step)
        for key, value in means.items():
            path = STAT_PATHS.get(key, "learner/" + "/".join(rr.escape_entity_path_part(p) for p in key.split("/")))
            self._scalar(path, value)
            if not math.isfinite(value):
                self._warn_once(f"nonfinite:{key}", f"{key} is {value} at update {update_step}")
        if self.demo_support is not None:
            self._scalar("learner/support/demo", self.demo_support)
        if rate is not None:
            self._scalar("learner/throughput/updates_per_s", rate)
        self._scalar("learner/replay/size", replay_size)
        self._scalar("learner/policy/version", policy_version)

    def log_support(self, update_step: int, replay_support: float | None, demo_support: float | None = None,
                    env_step: int | None = None) -> None:
        """Support indicator (Eq. 15) on replay states against demonstration states (either may be None).
        The demonstration value is kept and repeated with every later learner window (a reference line)."""
        if not self.enabled:
            return
        with self._lock:
            self._set_times(env_step=env_step, update_step=update_step)
            if replay_support is not None:
                self._scalar("learner/support/replay", _to_floats([replay_support])[0])
            if demo_support is not None:
                self.demo_support = _to_floats([demo_support])[0]
                self._scalar("learner/support/demo", self.demo_support)
            if self._due():
                self._flush_buffers()

    # ---- sim -----------------------------------------------------------------------------------
    def log_sim_step(self, env_step: int, delayed_reward: float, true_reward: float | None = None) -> None:
        """The delayed reward the learner sees (and optionally the true one), one sample per env step;
        buffered and sent as columns every `flush_s` seconds."""
        if not self.enabled:
            return
        with self._lock:
            self._times, self._wall = {"env_step": int(env_step)}, time.time()  # cheaper than _set_times
            self._scalar("sim/reward/delayed", delayed_reward)
            if true_reward is not None:
                self._scalar("sim/reward/true", true_reward)
            if self._due():
                self._flush_buffers()

    def log_episode(self, ep: EpisodeRecord) -> None:
        """A finished episode: training episodes under /sim/episode (true and delayed return, length),
        evaluation episodes under /evaluation/episode."""
        if not self.enabled:
            return
        with self._lock:
            root = "evaluation/episode" if ep.evaluation else "sim/episode"
            self._set_times(env_step=ep.env_step)
            self._scalar(f"{root}/true_return", ep.true_return)
            self._scalar(f"{root}/delayed_return", ep.delayed_return)
            self._scalar(f"{root}/length", ep.length)
            if self._due():
                self._flush_buffers()

    def log_evaluation(self, ev: EvaluationRecord) -> None:
        """An evaluation round (Section 5.1): each episode's true return (points), mean and mean +- std."""
        if not self.enabled:
            return
        with self._lock:
            self._set_times(env_step=ev.env_step)
            if ev.returns:
                self.rec.log("evaluation/returns", rr.Scalars(np.asarray(ev.returns, dtype=np.float64)))
            mean, std = ev.mean_return, ev.std_return
            self._scalar("evaluation/return/mean", mean)
            self._scalar("evaluation/return/upper", mean + std)
            self._scalar("evaluation/return/lower", mean - std)
            self._scalar("evaluation/std_return", std)
            self._scalar("evaluation/policy_version", ev.policy_version)
            self.rec.log("evaluation/log", rr.TextLog(
                f"env_step {ev.env_step}: return {mean:.1f} +- {std:.1f} over {len(ev.returns)} episodes "
                f"(policy v{ev.policy_version})", level="INFO"))
            if self._due():
                self._flush_buffers()

    # ---- robot ---------------------------------------------------------------------------------
    def _robot_track(self, model, entity: str, env_step: int, frame: int) -> _RobotTrack:
        """The entity's geometry, logged once at its first frame (not static: a static shape would be drawn
        untransformed, at the origin, at times before its first transform)."""
        track = self._robots.get(entity)
        if track is not None:
            return track
        self._set_times(env_step=env_step, sim_frame=frame)
        names = _geom_names(model)
        geoms, paths = [], []
        self.rec.log(entity, rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        for i in range(model.ngeom):
            if float(model.geom_rgba[i][3]) == 0.0 or int(model.geom_group[i]) > 2:
                continue  # invisible, or in a group MuJoCo's viewer hides by default
            prim = geom_primitive(model, i, self.plane_extent)
            if prim is None:
                self._warn_once(f"geom:{entity}:{int(model.geom_type[i])}",
                                f"{entity}: geom type {int(model.geom_type[i])} is not drawn")
                continue
            path = f"{entity}/{names[i]}"
            self.rec.log(path, prim)
            geoms.append(i)
            paths.append(path)
        root = 1 if model.nbody > 1 else 0
        track = _RobotTrack(geoms, paths, root_body=root)
        self._robots[entity] = track
        return track

    def log_robot(self, model, data, env_step: int, entity: str = "sim/robot", *, frame: int | None = None) -> None:
        """Draw the MuJoCo model's geoms at `data`'s state: the geometry once, then per-frame world
        transforms (geom_xpos, geom_xmat), buffered and sent as columns every `flush_s` seconds. Also
        logs `<entity>/root`, the root body's position (the 3D view's camera tracks it)."""
        if not self.enabled:
            return
        with self._lock:
            frame = self._sim_frame if frame is None else int(frame)
            track = self._robot_track(model, entity, env_step, frame)
            self._sim_frame = max(self._sim_frame, frame) + 1
            track.frames_xpos.append(np.array(data.geom_xpos[track.geoms], dtype=np.float32))
            track.frames_xmat.append(np.array(data.geom_xmat[track.geoms], dtype=np.float32))
            track.env_steps.append(int(env_step))
            track.sim_frames.append(frame)
            track.wall.append(time.time())
            track.root_pos.append(np.array(data.xpos[track.root_body], dtype=np.float32))
            if self._due():
                self._flush_buffers()

    def _flush_robot(self, entity: str, track: _RobotTrack) -> None:
        if not track.env_steps:
            return
        idx = [rr.TimeColumn("env_step", sequence=np.asarray(track.env_steps, dtype=np.int64)),
               rr.TimeColumn("sim_frame", sequence=np.asarray(track.sim_frames, dtype=np.int64)),
               rr.TimeColumn("wall_time", timestamp=np.asarray(track.wall))]
        xpos = np.stack(track.frames_xpos)  # [frames, geoms, 3]
        xmat = np.stack(track.frames_xmat).reshape(len(track.env_steps), len(track.geoms), 3, 3)
        for g, path in enumerate(track.paths):
            self.rec.send_columns(path, indexes=idx,
                                  columns=rr.Transform3D.columns(translation=xpos[:, g], mat3x3=xmat[:, g]))
        root = np.stack(track.root_pos)
        self.rec.send_columns(f"{entity}/root", indexes=idx, columns=rr.Transform3D.columns(translation=root))
        track.frames_xpos, track.frames_xmat, track.root_pos = [], [], []
        track.env_steps, track.sim_frames, track.wall = [], [], []

    def robot_due(self, request) -> bool:
        """Whether the frame of this sim-loop request (ActRequest) is drawn under the rate limits."""
        if request.evaluation:
            if self.robot_eval_episodes == 0:
                return True
            round_step, started = self._eval_drawn
            if request.step == 0:  # a new evaluation episode begins
                started = started + 1 if round_step == request.env_step else 1
                self._eval_drawn = (request.env_step, started)
            return self._eval_drawn[0] == request.env_step and self._eval_drawn[1] <= self.robot_eval_episodes
        return self.robot_train_every > 0 and request.episode_id % self.robot_train_every == 0

    def log_sim(self, loop, request, result, records: bool = True) -> None:
        """Everything the sim side shows for one fed request of a SimLoop (dac_ros.simloop): the delayed
        reward, the robot (rate limited), and, with `records`, finished episodes and evaluation rounds.
        The sim node calls this after `loop.feed()`; `attach_trainer` does it for the in-process trainer."""
        if not self.enabled or request is None:
            return
        with self._lock:
            t = result.transition
            if t is not None:
                self.log_sim_step(loop.env_step, t.reward, t.true_reward)
            # (a training episode's last step is not drawn: the loop has already reset that env)
            if self.robot_due(request) and not (t is not None and (t.terminated or t.truncated)):
                env = loop.eval_env if request.evaluation else loop.env
                base = env.unwrapped
                entity = "evaluation/robot" if request.evaluation else "sim/robot"
                self.log_robot(base.model, base.data, loop.env_step, entity, frame=request.seq)
            if records and result.episode is not None:
                self.log_episode(result.episode)
            if records and result.evaluation is not None:
                self.log_evaluation(result.evaluation)

    def _due(self) -> bool:
        return time.perf_counter() - self._last_flush >= self.flush_s

    def _flush_buffers(self) -> None:
        self._last_flush = time.perf_counter()
        self._flush_scalars()
        for entity, track in self._robots.items():
            self._flush_robot(entity, track)

    # ---- actors, bag recorder, anything else ----------------------------------------------------
    def log_scalars(self, root: str, values: Mapping[str, Any], *, env_step: int | None = None,
                    update_step: int | None = None) -> None:
        """Free-form scalars under `root` (e.g. 'actor/actor0', 'bag'): values[k] -> /<root>/<k>."""
        if not self.enabled:
            return
        with self._lock:
            self._set_times(env_step=env_step, update_step=update_step)
            keys = list(values)
            for k, v in zip(keys, _to_floats([values[k] for k in keys])):
                self._scalar(f"{root.strip('/')}/{k}", v)
            if self._due():
                self._flush_buffers()

    def log_text(self, text: str, level: str = "INFO", *, env_step: int | None = None) -> None:
        """A message in the run's text log view (entity /<node>/log)."""
        if not self.enabled:
            return
        with self._lock:
            self._set_times(env_step=env_step)
            self.rec.log(f"{self.node}/log", rr.TextLog(str(text), level=level))

    def log_config(self, name: str, values: Mapping[str, Any]) -> None:
        """Run properties (task, algorithm, seed, hyperparameters) shown in the recording's properties."""
        if not self.enabled:
            return
        flat = {k: (v if isinstance(v, (int, float, str, bool)) else str(v)) for k, v in values.items()}
        with self._lock:
            self.rec.send_property(name, rr.AnyValues(**flat))

    # ---- the in-process trainer ------------------------------------------------------------------
    def attach_trainer(self, trainer) -> RunLogger:
        """Hook the sim side of an InProcessTrainer (which already calls log_learner / log_episode /
        log_evaluation) so that the delayed reward and the robot are drawn too; logs the run config
        and the demonstrations' support. Returns self."""
        if not self.enabled:
            return self
        loop = trainer.loop
        request, feed = loop.request, loop.feed
        last: dict[str, Any] = {}

        def logged_request():
            req = request()
            last["req"] = req
            return req

        def logged_feed(action, policy_version=0):
            out = feed(action, policy_version)
            self.log_sim(loop, last.pop("req", None), out, records=False)
            return out

        loop.request, loop.feed = logged_request, logged_feed
        run = trainer.run
        self.log_config("run", {"task": run.task, "algorithm": run.algorithm, "seed": run.seed,
                                "total_steps": run.total_steps, "reward_delay": run.reward_delay})
        demo = getattr(trainer.core, "demo_stats", {}) or {}
        if "rnd/support_on_demos" in demo:
            self.log_support(0, None, demo["rnd/support_on_demos"], env_step=0)
        return self

    # ---- lifetime ------------------------------------------------------------------------------
    def flush(self) -> None:
        """Send everything buffered (a partial learner window, sim samples, robot frames)."""
        if not self.enabled or self.rec is None:
            return
        with self._lock:
            self._flush_learner()
            self._flush_buffers()
            self.rec.flush(timeout_sec=10.0)

    def close(self) -> None:
        """Flush and close the sinks (completes the .rrd file; stops a server this logger hosts)."""
        if self._closed:
            return
        self._closed = True
        if not self.enabled or self.rec is None:
            return
        self.flush()
        self.rec.disconnect()
        _LIVE.discard(self)

    def __enter__(self) -> RunLogger:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


_LIVE: weakref.WeakSet[RunLogger] = weakref.WeakSet()


@atexit.register
def _close_all() -> None:
    for logger in list(_LIVE):
        try:
            logger.close()
        except Exception:  # noqa: BLE001 - best effort at interpreter exit
            pass


# ---------------------------------------------------------------------------------------------
# Layout
# ---------------------------------------------------------------------------------------------
def make_blueprint(robot: str = "evaluation/robot") -> rrb.Blueprint:
    """The run's layout: learning curves, learner diagnostics, the robot in 3D and the text log."""
    # Every plot shows the whole timeline (a live viewer otherwise keeps the width it saw first and scrolls),
    # so learning curves line up with the losses; zooming still works.
    whole = rr.TimeRange(start=rr.TimeRangeBoundary.infinite(), end=rr.TimeRangeBoundary.infinite())

    def ts(**kw) -> rrb.TimeSeriesView:
        return rrb.TimeSeriesView(axis_x=rrb.TimeAxis(view_range=whole), **kw)

    learning = rrb.Vertical(
        ts(name="Evaluation return (true, undelayed)", origin="/evaluation",
           contents=["+ /evaluation/return/**", "+ /evaluation/returns"]),
        ts(name="Training episodes: true / delayed return", origin="/sim/episode",
           contents=["+ /sim/episode/true_return", "+ /sim/episode/delayed_return"]),
        ts(name="Delayed reward stream", origin="/sim/reward", contents=["+ /sim/reward/delayed"]),
    )
    learner = rrb.Vertical(
        ts(name="Critic losses (Q, V)", origin="/learner/loss", contents=["+ /learner/loss/q", "+ /learner/loss/v"]),
        ts(name="Policy & discriminator losses", origin="/learner/loss",
           contents=["+ /learner/loss/policy", "+ /learner/loss/discriminator"]),
        ts(name="Support (replay vs demo) & discriminator accuracy", origin="/learner",
           contents=["+ /learner/support/**", "+ /learner/discriminator/accuracy"]),
        ts(name="Augmented (KL) reward", origin="/learner/reward"),
    )
    other = "sim/robot" if robot == "evaluation/robot" else "evaluation/robot"
    views_3d = [rrb.Spatial3DView(name=f"Robot ({r.split('/')[0].replace('sim', 'training')})", origin=f"/{r}",
                                  eye_controls=rrb.EyeControls3D(position=[0.0, -3.5, 1.4], look_target=[0.0, 0.0, 0.7],
                                                                 eye_up=[0, 0, 1], tracking_entity=f"/{r}/root"))
                for r in (robot, other)]
    side = rrb.Vertical(
        rrb.Tabs(*views_3d),
        ts(name="Updates / s", origin="/learner/throughput"),
        ts(name="Replay size", origin="/learner/replay"),
        rrb.TextLogView(name="Log", origin="/"),
        row_shares=[3, 1, 1, 1.5],
    )
    return rrb.Blueprint(
        rrb.Horizontal(learning, learner, side, column_shares=[1, 1, 1.2]),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(timeline="env_step", state="collapsed"),
        collapse_panels=False,
    )


# ---------------------------------------------------------------------------------------------
# Factories for nodes and the trainer
# ---------------------------------------------------------------------------------------------
ENV_SINK, ENV_RUN_ID, ENV_DIR = "DAC_RERUN", "DAC_RUN_ID", "DAC_RERUN_DIR"
_PARAM_KEYS = {"learner_every": int, "flush_s": float, "robot_train_every": int, "robot_eval_episodes": int,
               "grpc_port": int, "web_port": int, "bind": str, "connect": str}


def make_logger(params: Mapping[str, Any] | None = None, *, node: str, **overrides: Any) -> RunLogger:
    """A RunLogger from node/launcher parameters, e.g. a dict of ROS parameter values:

        rerun      sink: rrd | serve | viewer | connect | none (or serve+rrd ...); env DAC_RERUN; default rrd
        run_id     the run's id; env DAC_RUN_ID; default a fresh one (give every node the same)
        rerun_dir  root of run directories; env DAC_RERUN_DIR; default runs
        rerun_<x>  any of learner_every, flush_s, robot_train_every, robot_eval_episodes, grpc_port,
                   web_port, bind, connect (e.g. rerun_grpc_port:=9877)
    Empty strings count as unset (ROS string parameters default to ''). `overrides` go to RunLogger."""
    p = {k: v for k, v in (params or {}).items() if v is not None and v != ""}
    kwargs: dict[str, Any] = {}
    for key, cast in _PARAM_KEYS.items():
        if f"rerun_{key}" in p:
            kwargs[key] = cast(p[f"rerun_{key}"])
    kwargs.update(overrides)
    sink = kwargs.pop("sink", None) or p.get("rerun") or os.environ.get(ENV_SINK) or "rrd"
    run_id = kwargs.pop("run_id", None) or p.get("run_id") or os.environ.get(ENV_RUN_ID) or new_run_id()
    out_dir = kwargs.pop("out_dir", None) or p.get("rerun_dir") or os.environ.get(ENV_DIR) or "runs"
    return RunLogger(str(run_id), node, str(sink), out_dir=out_dir, **kwargs)


def from_env(node: str, **overrides: Any) -> RunLogger:
    """make_logger from the environment only (DAC_RERUN, DAC_RUN_ID, DAC_RERUN_DIR)."""
    return make_logger(None, node=node, **overrides)


# ---------------------------------------------------------------------------------------------
# Reading recordings back (tests, scripts): Rerun's own .rrd reader, rerun.chunk.RrdReader
# ---------------------------------------------------------------------------------------------
@dataclass
class Rows:
    """One entity's rows: per timeline a list of times (None where a row lacks it), per component a list."""

    times: dict[str, list[int | None]] = field(default_factory=dict)
    components: dict[str, list[Any]] = field(default_factory=dict)
    static: dict[str, Any] = field(default_factory=dict)

    def __len__(self) -> int:
        return max((len(v) for v in self.components.values()), default=0)

    def series(self, timeline: str = "env_step", component: str = "Scalars:scalars") -> list[tuple[int, Any]]:
        """(time, value) pairs sorted by time, value the component's batch (list) at that row."""
        times, values = self.times.get(timeline, []), self.components.get(component, [])
        return sorted(((t, v) for t, v in zip(times, values) if t is not None and v is not None),
                      key=lambda x: x[0])


@dataclass
class LoadedRecording:
    recording_ids: set[str]
    application_ids: set[str]
    entities: dict[str, Rows]
    blueprints: int = 0

    def scalars(self, entity: str, timeline: str = "env_step") -> list[tuple[int, float]]:
        """(time, value) of a Scalars entity with one value per row."""
        rows = self.entities.get("/" + entity.strip("/"))
        if rows is None:
            raise KeyError(f"no entity {entity!r} in the recording; have {sorted(self.entities)[:40]}")
        return [(t, v[0]) for t, v in rows.series(timeline) if len(v) == 1]


def _column_values(col, field_) -> list[Any]:
    import pyarrow as pa

    if pa.types.is_timestamp(field_.type) or pa.types.is_duration(field_.type):
        col = col.cast(pa.int64())
    return col.to_pylist()


def load_rrd(paths: str | os.PathLike | Sequence[str | os.PathLike]) -> LoadedRecording:
    """Read one or more .rrd files (e.g. a run's part files) with rerun.chunk.RrdReader into plain Python
    lists per entity; rows of all files are concatenated (what the viewer does for one recording id)."""
    from rerun.chunk import RrdReader

    if isinstance(paths, (str, os.PathLike)):
        paths = [paths]
    rec_ids, app_ids, entities, blueprints = set(), set(), {}, 0
    for p in paths:
        reader = RrdReader(p)
        recs = reader.recordings()
        blueprints += len(reader.blueprints())
        for r in recs:
            rec_ids.add(r.recording_id)
            app_ids.add(r.application_id)
        for store in recs:
            for chunk in reader.stream(store=store):
                rb = chunk.to_record_batch()
                rows = entities.setdefault(chunk.entity_path, Rows())
                n = rb.num_rows
                if chunk.is_static:
                    for i, f in enumerate(rb.schema):
                        if (f.metadata or {}).get(b"rerun:kind") == b"data":
                            vals = _column_values(rb.column(i), f)
                            if vals:
                                rows.static[f.name] = vals[-1]
                    continue
                known = len(rows)
                seen_t, seen_c = set(), set()
                for i, f in enumerate(rb.schema):
                    kind = (f.metadata or {}).get(b"rerun:kind")
                    if kind == b"index":
                        lst = rows.times.setdefault(f.name, [None] * known)
                        lst.extend(_column_values(rb.column(i), f))
                        seen_t.add(f.name)
                    elif kind == b"data":
                        lst = rows.components.setdefault(f.name, [None] * known)
                        lst.extend(_column_values(rb.column(i), f))
                        seen_c.add(f.name)
                for name, lst in rows.times.items():
                    if name not in seen_t:
                        lst.extend([None] * n)
                for name, lst in rows.components.items():
                    if name not in seen_c:
                        lst.extend([None] * n)
    return LoadedRecording(rec_ids, app_ids, entities, blueprints)
