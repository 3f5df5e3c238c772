"""The launcher's live progress line, drawn from the run's own topics: the learner's /dac/status (steps,
updates, state) and /dac/evaluations (the last evaluation's mean return). The line has the format of
`dac_ros.run.session.format_progress`, the one `dac-train` shows:

    [launch] step 12,000/100,000 | 85 steps/s | 84 upd/s | eval 1234.5 @10,000 | 17m left | learner training
"""

from __future__ import annotations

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

        from dac_ros.ros import topics

        self.total_steps, self.learner = total_steps, learner
        self._lock = threading.Lock()
        # (time, env_step, update_step, state) of the learner's latest Status
        self._status: tuple[float, int, int, Any] | None = None
        self._mark: tuple[float, int, int, Any] | None = None  # the sample the rates are measured from
        self._rates = (0.0, 0.0)
        self._eval: tuple[int, float] | None = None
        self.context = rclpy.Context()
        rclpy.init(
            args=[], context=self.context, domain_id=domain_id, signal_handler_options=SignalHandlerOptions.NO
        )  # not the launcher's name:=value arguments
        self.node = rclpy.create_node("launch_progress", context=self.context)
        self.node.create_subscription(Status, topics.STATUS, self._on_status, topics.STATUS_SUB_QOS)
        self.node.create_subscription(EvaluationResult, topics.EVALUATIONS, self._on_evaluation, topics.RESULTS_QOS)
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

    def _on_evaluation(self, msg) -> None:
        with self._lock:
            if self._eval is None or msg.env_step >= self._eval[0]:
                self._eval = (int(msg.env_step), float(msg.mean_return))

    def line(self) -> str:
        """The progress line, or "" before the learner's first Status."""
        with self._lock:
            if self._status is None:
                return ""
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
