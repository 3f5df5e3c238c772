"""MuJoCo models drawn in Rerun: each visible geom as a Rerun primitive in its own frame, logged once,
then per-frame world transforms (geom_xpos, geom_xmat) buffered and sent as columns; `<entity>/root`
carries the root body's position (the 3D view's camera tracks it). Frames are rate limited per episode."""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import rerun as rr

from dac_ros.viz.stream import Stream

# mjtGeom: plane, hfield, sphere, capsule, ellipsoid, cylinder, box, mesh
_GEOM_PLANE, _GEOM_HFIELD, _GEOM_SPHERE, _GEOM_CAPSULE, _GEOM_ELLIPSOID, _GEOM_CYLINDER, _GEOM_BOX, _GEOM_MESH = range(
    8
)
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
        return rr.Capsules3D(
            lengths=[2 * size[1]], radii=[size[0]], translations=[[0, 0, -size[1]]], colors=color, fill_mode="solid"
        )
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
        return rr.Mesh3D(
            vertex_positions=np.asarray(model.mesh_vert[v0 : v0 + nv]),
            triangle_indices=np.asarray(model.mesh_face[f0 : f0 + nf]),
            albedo_factor=color[0],
        )
    return None


def geom_names(model) -> list[str]:
    """One unique, escaped entity path part per geom (its MuJoCo name, else geom_<i>)."""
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
class RobotTrack:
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


class Robots:
    """The drawn robot entities (e.g. sim/robot, evaluation/robot) and the rate limits on their frames.

    Args:
        plane_extent: half size of an infinite (size 0) plane.
        train_every: draw every step of one training episode in this many (0: never).
        eval_episodes: draw every step of this many evaluation episodes per round (0: all).
    """

    def __init__(self, plane_extent: float, train_every: int, eval_episodes: int):
        self.plane_extent = float(plane_extent)
        self.train_every, self.eval_episodes = int(train_every), int(eval_episodes)
        self.tracks: dict[str, RobotTrack] = {}
        self.sim_frame = 0  # the next frame number when the caller gives none
        self._eval_drawn: tuple[int, int] = (-1, 0)  # (env_step of the round, eval episodes started)

    def due(self, request) -> bool:
        """Whether the frame of this sim-loop request (ActRequest) is drawn under the rate limits."""
        if request.evaluation:
            if self.eval_episodes == 0:
                return True
            round_step, started = self._eval_drawn
            if request.step == 0:  # a new evaluation episode begins
                started = started + 1 if round_step == request.env_step else 1
                self._eval_drawn = (request.env_step, started)
            return self._eval_drawn[0] == request.env_step and self._eval_drawn[1] <= self.eval_episodes
        return self.train_every > 0 and request.episode_id % self.train_every == 0

    def _track(self, stream: Stream, model, entity: str, env_step: int, frame: int) -> RobotTrack:
        """The entity's geometry, logged once at its first frame (not static: a static shape would be drawn
        untransformed, at the origin, at times before its first transform)."""
        track = self.tracks.get(entity)
        if track is not None:
            return track
        stream.set_times(env_step=env_step, sim_frame=frame)
        names = geom_names(model)
        geoms, paths = [], []
        stream.log(entity, rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        for i in range(model.ngeom):
            if float(model.geom_rgba[i][3]) == 0.0 or int(model.geom_group[i]) > 2:
                continue  # invisible, or in a group MuJoCo's viewer hides by default
            prim = geom_primitive(model, i, self.plane_extent)
            if prim is None:
                stream.warn_once(
                    f"geom:{entity}:{int(model.geom_type[i])}",
                    f"{entity}: geom type {int(model.geom_type[i])} is not drawn",
                )
                continue
            path = f"{entity}/{names[i]}"
            stream.log(path, prim)
            geoms.append(i)
            paths.append(path)
        root = 1 if model.nbody > 1 else 0
        track = RobotTrack(geoms, paths, root_body=root)
        self.tracks[entity] = track
        return track

    def add_frame(self, stream: Stream, model, data, env_step: int, entity: str, frame: int | None) -> None:
        """Buffer one frame of `data`'s state (the geometry is logged at the entity's first frame)."""
        frame = self.sim_frame if frame is None else int(frame)
        track = self._track(stream, model, entity, env_step, frame)
        self.sim_frame = max(self.sim_frame, frame) + 1
        track.frames_xpos.append(np.array(data.geom_xpos[track.geoms], dtype=np.float32))
        track.frames_xmat.append(np.array(data.geom_xmat[track.geoms], dtype=np.float32))
        track.env_steps.append(int(env_step))
        track.sim_frames.append(frame)
        track.wall.append(time.time())
        track.root_pos.append(np.array(data.xpos[track.root_body], dtype=np.float32))

    def flush(self, stream: Stream) -> None:
        for entity, track in self.tracks.items():
            self._flush_track(stream, entity, track)

    @staticmethod
    def _flush_track(stream: Stream, entity: str, track: RobotTrack) -> None:
        if not track.env_steps:
            return
        idx = [
            rr.TimeColumn("env_step", sequence=np.asarray(track.env_steps, dtype=np.int64)),
            rr.TimeColumn("sim_frame", sequence=np.asarray(track.sim_frames, dtype=np.int64)),
            rr.TimeColumn("wall_time", timestamp=np.asarray(track.wall)),
        ]
        xpos = np.stack(track.frames_xpos)  # [frames, geoms, 3]
        xmat = np.stack(track.frames_xmat).reshape(len(track.env_steps), len(track.geoms), 3, 3)
        for g, path in enumerate(track.paths):
            stream.send_columns(path, idx, rr.Transform3D.columns(translation=xpos[:, g], mat3x3=xmat[:, g]))
        root = np.stack(track.root_pos)
        stream.send_columns(f"{entity}/root", idx, rr.Transform3D.columns(translation=root))
        track.frames_xpos, track.frames_xmat, track.root_pos = [], [], []
        track.env_steps, track.sim_frames, track.wall = [], [], []
