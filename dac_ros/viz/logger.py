"""RunLogger, one process's view of the run's Rerun recording, and `make_logger`, its factory for nodes.

RunLogger is a run session observer (dac_ros.run.hooks.RunHooks). It composes the pieces of this package: the
sinks (`sinks.open_recording`), the time-stamped scalar buffer (`stream.Stream`), the learner's windows
(`learner_stats.LearnerStats`), the drawn robots (`geometry.Robots`) and the layout
(`blueprint.send_layout`); it holds the lock and the flush timer."""

from __future__ import annotations

import atexit
import dataclasses
import os
import sys
import threading
import time
import weakref
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import rerun as rr

from dac_ros.run.evaluation import EpisodeRecord, EvaluationRecord
from dac_ros.run.hooks import RunHooks
from dac_ros.viz.blueprint import send_layout
from dac_ros.viz.geometry import Robots
from dac_ros.viz.learner_stats import LearnerStats
from dac_ros.viz.sinks import DEFAULT_GRPC_PORT, DEFAULT_WEB_PORT, new_run_id, open_command, open_recording, parse_sink
from dac_ros.viz.stream import Stream, to_floats


class RunLogger(RunHooks):
    """One node's view of the run's Rerun recording. All methods are cheap no-ops for sink 'none'.

    A run session observer (`dac_ros.run.hooks.RunHooks`): `InProcessTrainer(run, hooks=[logger])` logs the
    whole in-process run; the nodes call the `log_*` methods of what they own.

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

    def __init__(
        self,
        run_id: str,
        node: str,
        sink: str = "rrd",
        path: str | os.PathLike | None = None,
        *,
        out_dir: str | os.PathLike = "runs",
        learner_every: int = 100,
        robot_train_every: int = 20,
        robot_eval_episodes: int = 1,
        flush_s: float | None = None,
        grpc_port: int = DEFAULT_GRPC_PORT,
        web_port: int = DEFAULT_WEB_PORT,
        bind: str = "0.0.0.0",
        connect: str | None = None,
        blueprint: bool | None = None,
        plane_extent: float = 5.0,
        quiet: bool = False,
    ):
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
        self.grpc_port, self.web_port, self.bind = int(grpc_port), int(web_port), bind
        self.enabled = self.mode != "none"
        self.rrd_path: Path | None = None
        self.grpc_url: str | None = None
        self.web_url: str | None = None
        self.messages: list[str] = []  # what was printed about where the data goes
        self.quiet = quiet
        self.learner = LearnerStats(self.learner_every)
        self.robots = Robots(plane_extent, robot_train_every, robot_eval_episodes)
        self._lock = threading.RLock()
        self._closed = False
        self._last_flush = time.perf_counter()
        self.flush_s = 2.0
        self.rec: rr.RecordingStream | None = None
        self.stream: Stream | None = None
        if not self.enabled:
            return
        opened = open_recording(
            self.run_id,
            self.node,
            self.mode,
            self.save_rrd,
            path=path,
            out_dir=out_dir,
            flush_s=flush_s,
            grpc_port=self.grpc_port,
            web_port=self.web_port,
            bind=bind,
            connect=connect,
            say=self._say,
        )
        self.rec, self.mode, self.save_rrd, self.flush_s = opened.rec, opened.mode, opened.save_rrd, opened.flush_s
        self.rrd_path, self.grpc_url, self.web_url = opened.rrd_path, opened.grpc_url, opened.web_url
        self.stream = Stream(self.rec, self.node)
        if blueprint is None:
            blueprint = self.node in ("learner", "trainer", "launcher")
        if blueprint:  # layout, series styles and the recording's name: sent once, by one process
            send_layout(self.rec, self.run_id)
        _LIVE.add(self)

    @property
    def _stream(self) -> Stream:
        """The open stream (the logging methods run only when `enabled`: __init__ opened it then)."""
        assert self.stream is not None
        return self.stream

    def _say(self, msg: str) -> None:
        self.messages.append(msg)
        if not self.quiet:
            print(msg, file=sys.stderr, flush=True)

    def open_command(self) -> str:
        """The line that opens every part file of this run: rerun runs/<run_id>/rerun/*.rrd."""
        return open_command(self.rrd_path, self.grpc_port)

    def _flush_if_due(self) -> None:
        if time.perf_counter() - self._last_flush >= self.flush_s:
            self._flush_buffers()

    def _flush_buffers(self) -> None:
        self._last_flush = time.perf_counter()
        self._stream.flush_scalars()
        self.robots.flush(self._stream)

    # ---- learner -------------------------------------------------------------------------------
    def log_learner(
        self,
        update_step: int,
        env_step: int,
        stats: Mapping[str, Any] | None,
        replay_size: int = 0,
        policy_version: int = 0,
        updates_per_s: float | None = None,
    ) -> None:
        """One update's statistics (scalar tensors or floats); averaged and logged every `learner_every`
        updates, at the window's last update_step/env_step. Converts tensors once per window."""
        if not self.enabled or stats is None:
            return
        with self._lock:
            if self.learner.add(update_step, env_step, stats, replay_size, policy_version, updates_per_s):
                self.learner.flush(self._stream)
                self._flush_if_due()

    def log_support(
        self,
        update_step: int,
        replay_support: float | None,
        demo_support: float | None = None,
        env_step: int | None = None,
    ) -> None:
        """Support indicator (Eq. 15) on replay states against demonstration states (either may be None).
        The demonstration value is kept and repeated with every later learner window (a reference line)."""
        if not self.enabled:
            return
        with self._lock:
            self.learner.support(self._stream, update_step, replay_support, demo_support, env_step)
            self._flush_if_due()

    # ---- sim -----------------------------------------------------------------------------------
    def log_sim_step(self, env_step: int, delayed_reward: float, true_reward: float | None = None) -> None:
        """The delayed reward the learner sees (and optionally the true one), one sample per env step;
        buffered and sent as columns every `flush_s` seconds."""
        if not self.enabled:
            return
        with self._lock:
            self._stream.set_env_step_buffered(env_step)
            self._stream.scalar("sim/reward/delayed", delayed_reward)
            if true_reward is not None:
                self._stream.scalar("sim/reward/true", true_reward)
            self._flush_if_due()

    def log_episode(self, ep: EpisodeRecord) -> None:
        """A finished episode: training episodes under /sim/episode (true and delayed return, length),
        evaluation episodes under /evaluation/episode."""
        if not self.enabled:
            return
        with self._lock:
            root = "evaluation/episode" if ep.evaluation else "sim/episode"
            self._stream.set_times(env_step=ep.env_step)
            self._stream.scalar(f"{root}/true_return", ep.true_return)
            self._stream.scalar(f"{root}/delayed_return", ep.delayed_return)
            self._stream.scalar(f"{root}/length", ep.length)
            self._flush_if_due()

    def log_evaluation(self, ev: EvaluationRecord) -> None:
        """An evaluation round (Section 5.1): each episode's true return (points), mean and mean +- std."""
        if not self.enabled:
            return
        with self._lock:
            s = self._stream
            s.set_times(env_step=ev.env_step)
            if ev.returns:
                s.log("evaluation/returns", rr.Scalars(np.asarray(ev.returns, dtype=np.float64)))
            mean, std = ev.mean_return, ev.std_return
            s.scalar("evaluation/return/mean", mean)
            s.scalar("evaluation/return/upper", mean + std)
            s.scalar("evaluation/return/lower", mean - std)
            s.scalar("evaluation/std_return", std)
            s.scalar("evaluation/policy_version", ev.policy_version)
            s.log(
                "evaluation/log",
                rr.TextLog(
                    f"env_step {ev.env_step}: return {mean:.1f} +- {std:.1f} over {len(ev.returns)} episodes "
                    f"(policy v{ev.policy_version})",
                    level="INFO",
                ),
            )
            self._flush_if_due()

    def log_robot(self, model, data, env_step: int, entity: str = "sim/robot", *, frame: int | None = None) -> None:
        """Draw the MuJoCo model's geoms at `data`'s state (dac_ros.viz.geometry): the geometry once, then
        per-frame world transforms, buffered and sent as columns every `flush_s` seconds."""
        if not self.enabled:
            return
        with self._lock:
            self.robots.add_frame(self._stream, model, data, env_step, entity, frame)
            self._flush_if_due()

    def robot_due(self, request) -> bool:
        """Whether the frame of this sim-loop request (ActRequest) is drawn under the rate limits."""
        return self.robots.due(request)

    def log_sim(self, loop, request, result, records: bool = True) -> None:
        """Everything the sim side shows for one fed request of a SimLoop (dac_ros.run.simloop): the delayed
        reward, the robot (rate limited), and, with `records`, finished episodes and evaluation rounds.
        The sim node calls this after `loop.feed()`; `on_sim_step` does it for the in-process trainer."""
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
                if hasattr(base, "model") and hasattr(base, "data"):  # a MuJoCo scene (other environments: none)
                    self.log_robot(base.model, base.data, loop.env_step, entity, frame=request.seq)
            if records and result.episode is not None:
                self.log_episode(result.episode)
            if records and result.evaluation is not None:
                self.log_evaluation(result.evaluation)

    # ---- actors, bag recorder, anything else ----------------------------------------------------
    def log_scalars(
        self, root: str, values: Mapping[str, Any], *, env_step: int | None = None, update_step: int | None = None
    ) -> None:
        """Free-form scalars under `root` (e.g. 'actor/actor0', 'bag'): values[k] -> /<root>/<k>."""
        if not self.enabled:
            return
        with self._lock:
            self._stream.set_times(env_step=env_step, update_step=update_step)
            keys = list(values)
            for k, v in zip(keys, to_floats([values[k] for k in keys])):
                self._stream.scalar(f"{root.strip('/')}/{k}", v)
            self._flush_if_due()

    def log_text(self, text: str, level: str = "INFO", *, env_step: int | None = None) -> None:
        """A message in the run's text log view (entity /<node>/log)."""
        if not self.enabled:
            return
        with self._lock:
            self._stream.set_times(env_step=env_step)
            self._stream.log(f"{self.node}/log", rr.TextLog(str(text), level=level))

    def log_config(self, name: str, values: Mapping[str, Any]) -> None:
        """Run properties (task, algorithm, seed, hyperparameters) shown in the recording's properties."""
        if not self.enabled:
            return
        flat = {k: (v if isinstance(v, (int, float, str, bool)) else str(v)) for k, v in values.items()}
        assert self.rec is not None
        with self._lock:
            self.rec.send_property(name, rr.AnyValues(drop_untyped_nones=True, **flat))

    # ---- the run session's hooks (dac_ros.run.hooks.RunHooks) ---------------------------------------
    def on_start(self, run, algo_config, demo_stats: Mapping[str, float]) -> None:
        """The run's config in the recording's properties, and the demonstrations' support unless
        `on_demonstrations` logged it already."""
        self.log_config(
            "run",
            {
                "task": run.task,
                "algorithm": run.algorithm,
                "seed": run.seed,
                "total_steps": run.total_steps,
                "reward_delay": run.reward_delay,
            },
        )
        if "rnd/support_on_demos" in (demo_stats or {}) and self.learner.demo_support is None:
            self.log_support(0, None, demo_stats["rnd/support_on_demos"], env_step=0)

    def on_demonstrations(self, update_step: int, env_step: int, demo_stats: Mapping[str, float]) -> None:
        """DAC's support estimate on the demonstration states (Eq. 15), when it was fitted."""
        if "rnd/support_on_demos" in (demo_stats or {}):
            self.log_support(update_step, None, demo_stats["rnd/support_on_demos"], env_step=env_step)

    def on_sim_step(self, loop, request, outcome) -> None:
        """The in-process sim side: delayed reward and robot (episodes and evaluations come as their hooks)."""
        self.log_sim(loop, request, outcome, records=False)

    def on_learner(
        self, update_step: int, env_step: int, stats: Mapping[str, Any] | None, replay_size: int, policy_version: int
    ) -> None:
        self.log_learner(update_step, env_step, stats, replay_size=replay_size, policy_version=policy_version)

    def on_episode(self, record: EpisodeRecord) -> None:
        self.log_episode(record)

    def on_evaluation(self, record: EvaluationRecord) -> None:
        self.log_evaluation(record)

    def on_close(self) -> None:
        """Flush (the logger's owner closes it)."""
        self.flush()

    # ---- lifetime ------------------------------------------------------------------------------
    def flush(self) -> None:
        """Send everything buffered (a partial learner window, sim samples, robot frames)."""
        if not self.enabled or self.rec is None:
            return
        with self._lock:
            self.learner.flush(self._stream)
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
# The factory for nodes, the launcher and the trainer
# ---------------------------------------------------------------------------------------------
ENV_SINK, ENV_RUN_ID, ENV_DIR = "DAC_RERUN", "DAC_RUN_ID", "DAC_RERUN_DIR"


def make_logger(params: Mapping[str, Any] | None = None, *, node: str, **overrides: Any) -> RunLogger:
    """A RunLogger from node/launcher parameters, e.g. a dict of ROS parameter values: `run_id` (env DAC_RUN_ID;
    default a fresh one: give every node the same) and the Rerun options of `dac_ros.config.RerunConfig`
    under their parameter names (`rerun`, `rerun_dir`, `rerun_<field>`; `dac_ros.config.RERUN_PARAMS`), with
    its defaults and environment fallbacks. Empty strings count as unset. `overrides` go to RunLogger."""
    from dac_ros.config import RerunConfig

    p = dict(params or {})
    cfg = RerunConfig.from_params(p).resolved()
    kwargs: dict[str, Any] = {f.name: getattr(cfg, f.name) for f in dataclasses.fields(cfg)}
    kwargs["connect"] = cfg.connect or None
    kwargs.update(overrides)
    sink, out_dir = kwargs.pop("sink"), kwargs.pop("out_dir")
    run_id = kwargs.pop("run_id", None) or p.get("run_id") or os.environ.get(ENV_RUN_ID) or new_run_id()
    return RunLogger(str(run_id), node, str(sink), out_dir=out_dir, **kwargs)
