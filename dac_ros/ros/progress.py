"""The launcher's live progress line, drawn from the run's own topics: the learner's /dac/progress (its phase,
with the phase's detail, steps, rates and the time left over the phases ahead: `RunSession.progress()`), and
before the learner's first report its /dac/status and /dac/evaluations. The line has the format of
`dac_ros.run.session.format_progress`, the one `dac-train` shows, from the first second:

    [launch] starting: 4s, waiting for the learner's first report (it imports torch, then builds the run)
    [launch] compile: the dac update (cache /root/.cache/dac_ros/inductor) | 12s so far | ~4m left | learner starting
    [launch] support estimate: epoch 37/200, loss 0.0312 | 40s so far | ~3m left | learner demonstrations
    [launch] step 12,000/100,000 | 85 steps/s | 84 upd/s | eval 1234.5 @10,000 | ~17m left | learner training
"""

from __future__ import annotations

import json
import threading
import time
from typing import Any

from dac_ros.run.session import format_progress


class ProgressMonitor:
    """A small rclpy node on the run's domain, spun on a daemon thread; `line()` is safe from any thread."""

    def __init__(self, domain_id: int, total_steps: int, learner: str = "learner"):
        import rclpy
        from dac_msgs.msg import EvaluationResult, Status
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.signals import SignalHandlerOptions
        from std_msgs.msg import String

        from dac_ros.ros import topics

        self.total_steps, self.learner = total_steps, learner
        self._lock = threading.Lock()
        # (time, env_step, update_step, state) of the learner's latest Status
        self._status: tuple[float, int, int, Any] | None = None
        self._mark: tuple[float, int, int, Any] | None = None  # the sample the rates are measured from
        self._rates = (0.0, 0.0)
        self._eval: tuple[int, float] | None = None
        self._progress: tuple[float, dict[str, Any]] | None = None  # (time received, the learner's latest report)
        self.started = time.monotonic()
        self.context = rclpy.Context()
        rclpy.init(
            args=[], context=self.context, domain_id=domain_id, signal_handler_options=SignalHandlerOptions.NO
        )  # not the launcher's name:=value arguments
        self.node = rclpy.create_node("launch_progress", context=self.context)
        self.node.create_subscription(Status, topics.STATUS, self._on_status, topics.STATUS_SUB_QOS)
        self.node.create_subscription(EvaluationResult, topics.EVALUATIONS, self._on_evaluation, topics.RESULTS_QOS)
        self.node.create_subscription(String, topics.PROGRESS, self._on_progress, topics.PROGRESS_QOS)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.thread = threading.Thread(target=self._spin, name="progress", daemon=True)
        self.thread.start()

    def _spin(self) -> None:
        try:
            while self.context.ok():
                self.executor.spin_once(timeout_sec=0.2)
        except Exception:  # the context went down under us during close(): the monitor just stops
            pass

    def _on_status(self, msg) -> None:
        if msg.node != self.learner:
            return
        now = time.monotonic()
        with self._lock:
            self._status = (now, int(msg.env_step), int(msg.update_step), msg.state)
            if self._mark is None:
                self._mark = self._status
            elif now - self._mark[0] >= 5.0:
                dt = now - self._mark[0]
                self._rates = ((msg.env_step - self._mark[1]) / dt, (msg.update_step - self._mark[2]) / dt)
                self._mark = self._status

    def _on_progress(self, msg) -> None:
        try:
            p = json.loads(msg.data)
        except ValueError:
            return
        if not isinstance(p, dict) or p.get("node") != self.learner:
            return
        with self._lock:
            self._progress = (time.monotonic(), p)

    @property
    def phase(self) -> str:
        """The learner's current phase ('' before its first report)."""
        with self._lock:
            return str(self._progress[1].get("phase", "")) if self._progress is not None else ""

    def _on_evaluation(self, msg) -> None:
        with self._lock:
            if self._eval is None or msg.env_step >= self._eval[0]:
                self._eval = (int(msg.env_step), float(msg.mean_return))

    def line(self) -> str:
        """The progress line: the learner's latest report, its times moved on by the time since it came (a
        compile reports once, at its start); before any, what is known of the start."""
        with self._lock:
            report = self._progress
            state = self._status[3] if self._status is not None else ""
        if report is not None:
            received, p = report
            passed = time.monotonic() - received
            p = {k: (float("nan") if v is None else v) for k, v in p.items()}
            p["phase_elapsed"] = float(p.get("phase_elapsed", 0.0)) + passed
            if p.get("phase") in ("compile", "demonstrations", "support"):
                p["seconds_left"] = max(float(p.get("seconds_left", 0.0)) - passed, 0.0)
            return f"{format_progress(p)} | learner {state or p.get('state', '')}"
        with self._lock:
            if self._status is None:
                waited = time.monotonic() - self.started
                return (
                    f"starting: {waited:.0f}s, waiting for the learner's first report (it imports torch, then "
                    "builds the run)"
                )
            _, env_step, update_step, state = self._status
            steps_s, updates_s = self._rates
            last_step, last_return = self._eval if self._eval is not None else (-1, float("nan"))
        left = max(self.total_steps - env_step, 0)
        p = {
            "env_step": env_step,
            "total_steps": self.total_steps,
            "update_step": update_step,
            "steps_per_s": steps_s,
            "updates_per_s": updates_s,
            "last_eval_step": last_step,
            "last_eval_return": last_return,
            "seconds_left": left / steps_s if steps_s > 0 else float("nan"),
        }
        return f"{format_progress(p)} | learner {state}"

    def close(self) -> None:
        try:
            self.executor.shutdown(timeout_sec=2.0)
            self.node.destroy_node()
            self.context.try_shutdown()
        except Exception:  # shutting down a monitor must never change the run's outcome
            pass
        self.thread.join(timeout=2.0)
