"""What every node shares: the base class (parameters, Status, counted rejections) and main(): rclpy.init,
spin until the node is finished or stopped (Ctrl-C, SIGTERM), a clean shutdown either way.

SIGINT and SIGTERM only set a flag (rclpy's own handlers are off): the callback running then completes, so
the node is never interrupted inside an update, and `close()` saves a consistent final state. A second
signal raises KeyboardInterrupt at once (the user insists)."""

from __future__ import annotations

import ctypes
import faulthandler
import os
import platform
import signal
import sys
import threading
import time
from collections import Counter
from collections.abc import Callable
from typing import Any

import rclpy
from dac_msgs.msg import Status
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

from dac_ros.ros.checks import Counters
from dac_ros.ros.params import RERUN, NodeParameters
from dac_ros.ros.topics import STATUS, STATUS_QOS

LOG_FIRST = 10
"""Rejections of one kind logged one by one; after that every LOG_EVERY-th, with the running count."""
LOG_EVERY = 100
SPIN_DOWN_TIMEOUT = 30.0
"""Seconds a finished node may take, beyond its linger, to leave the spin loop before it exits regardless."""
TEARDOWN_TIMEOUT = 15.0
"""Seconds the executor, node and rclpy shutdown (and interpreter exit) may take after close()."""


def ros_environment() -> None:
    """Defaults scripts/env.sh would set, for a node started without it (read by rcl at init)."""
    os.environ.setdefault("AMENT_PREFIX_PATH", sys.prefix)
    os.environ.setdefault("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp")
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")


def make_executor():
    """The events executor (several times less overhead per message) unless DAC_ROS_EXECUTOR=single."""
    if os.environ.get("DAC_ROS_EXECUTOR", "events") != "single":
        try:
            from rclpy.experimental import EventsExecutor

            return EventsExecutor()
        except ImportError:
            pass
    from rclpy.executors import SingleThreadedExecutor

    return SingleThreadedExecutor()


class _NativeExitTimer:
    """A timer that ends the process with `code` without needing the GIL: POSIX timer_create with
    SIGEV_THREAD, whose notify function is libc's `_exit` and whose value is the code (union sigval is passed
    in the first integer argument register on x86-64 and aarch64, so `_exit` reads `sival_int`). A teardown
    hung in C while holding the GIL (a DDS node destroy) starves every Python thread, the watchdog's timer
    included; this one still fires. Unavailable (not glibc on x86-64/aarch64): `start` returns False."""

    CLOCK_MONOTONIC, SIGEV_THREAD = 1, 2

    class _SigEvent(ctypes.Structure):  # struct sigevent (64 bytes): sigval, signo, notify, then the union
        _fields_ = [("sival_int", ctypes.c_int), ("_sival_pad", ctypes.c_int), ("signo", ctypes.c_int),
                    ("notify", ctypes.c_int), ("function", ctypes.c_void_p), ("attribute", ctypes.c_void_p),
                    ("_pad", ctypes.c_int * 8)]

    class _ITimerSpec(ctypes.Structure):
        _fields_ = [("interval_sec", ctypes.c_long), ("interval_nsec", ctypes.c_long),
                    ("value_sec", ctypes.c_long), ("value_nsec", ctypes.c_long)]

    def __init__(self):
        self.timer_id: ctypes.c_void_p | None = None
        self.libc = None
        if sys.platform.startswith("linux") and platform.machine() in ("x86_64", "aarch64"):
            try:
                libc = ctypes.CDLL(None)
                if all(hasattr(libc, f) for f in ("timer_create", "timer_settime", "timer_delete", "_exit")):
                    self.libc = libc
            except OSError:
                pass

    def start(self, seconds: float, code: int) -> bool:
        self.cancel()
        if self.libc is None:
            return False
        event = self._SigEvent(sival_int=code, notify=self.SIGEV_THREAD,
                               function=ctypes.cast(self.libc._exit, ctypes.c_void_p).value)
        timer_id = ctypes.c_void_p()
        if self.libc.timer_create(self.CLOCK_MONOTONIC, ctypes.byref(event), ctypes.byref(timer_id)) != 0:
            return False
        spec = self._ITimerSpec(value_sec=int(seconds), value_nsec=int((seconds % 1) * 1e9))
        if self.libc.timer_settime(timer_id, 0, ctypes.byref(spec), None) != 0:
            self.libc.timer_delete(timer_id)
            return False
        self.timer_id = timer_id
        return True

    def cancel(self) -> None:
        if self.timer_id is not None:
            self.libc.timer_delete(self.timer_id)
            self.timer_id = None


class ExitWatchdog:
    """Ends the process with the node's exit code should shutting down hang (a DDS or executor teardown that
    never returns, and that neither SIGINT nor SIGTERM can interrupt): it first prints every thread's stack.
    A Python timer does it; for a hang that holds the GIL (seen once in CI: an actor's `destroy_node`, inside
    rclpy's C++ node destroy), faulthandler's C-level timer prints the stacks 5 s later and a native timer
    ends the process with the same code 1 s after that (where no native timer is available, faulthandler
    exits, with code 1)."""

    def __init__(self):
        self.timer: threading.Timer | None = None
        self.native = _NativeExitTimer()

    def arm(self, seconds: float, code: int, what: str) -> None:
        self.disarm()

        def fire() -> None:
            print(f"[WARN] {what} did not end within {seconds:g} s; exiting with code {code}; stacks:",
                  file=sys.stderr, flush=True)
            faulthandler.dump_traceback(all_threads=True)
            sys.stdout.flush()
            os._exit(code)

        self.timer = threading.Timer(seconds, fire)
        self.timer.daemon = True
        self.timer.start()
        native = self.native.start(seconds + 6.0, code)
        faulthandler.dump_traceback_later(seconds + 5.0, exit=not native)

    def disarm(self) -> None:
        if self.timer is not None:
            self.timer.cancel()
            self.timer = None
            faulthandler.cancel_dump_traceback_later()
            self.native.cancel()


class DacNode(Node):
    """Base of the sim, actor and learner nodes: declared parameters, periodic Status, counted rejections."""

    def __init__(self, name: str, settings: list[str]):
        super().__init__(name)
        self.counters = Counters()
        self.state = "starting"
        self.finished = False
        self.exit_code = 0
        self.watchdog = ExitWatchdog()
        self.linger = 1.0
        """Seconds to keep spinning once finished, so reliable messages reach their readers."""
        self._logged: Counter[str] = Counter()
        self.params = NodeParameters(self, [*settings, *RERUN], on_rejected=self.parameter_rejected,
                                     on_change=self.parameter_changed)
        from dac_ros.viz import make_logger

        self.viz = make_logger({k: self.params[k] for k in ("run_id", *RERUN) if k in self.params.values},
                               node=self.get_name())  # as renamed: sim1 of a fleet writes sim1.rrd
        """This node's part of the run's Rerun recording (dac_ros.viz.RunLogger; sink 'none': no-ops)."""
        self.run_id = self.params["run_id"] if "run_id" in self.params.values else ""
        self.incarnation = 0
        """Learner: its start time in ms (Status, PolicyWeights, TrainerAck); 0 for the other nodes."""
        self.stopped = False
        """Set by SIGINT/SIGTERM: the node stops after the running callback and close() saves its state."""
        self.status_pub = self.create_publisher(Status, STATUS, STATUS_QOS)
        self._status_timer = self.create_timer(self.params["status_period"], self.publish_status)
        self.get_logger().info(f"{self.params.run.algorithm} on {self.params.run.task}, seed {self.params.run.seed}"
                               + (f", run {self.run_id}" if self.run_id else ""))

    # ---- Status ---------------------------------------------------------------------------------------
    def status(self) -> Status:
        """This node's Status message (subclasses fill in their figures)."""
        raise NotImplementedError

    def publish_status(self) -> None:
        self.status_pub.publish(self.status())

    def set_state(self, state: str) -> None:
        if state != self.state:
            self.state = state
            self.publish_status()

    # ---- rejections -----------------------------------------------------------------------------------
    def reject(self, kind: str, reason: str) -> None:
        """Count a rejection of `kind` in Status and log it (rate-limited per kind)."""
        self.counters.reject(kind, reason)
        self.log_rejection(kind, reason)

    def log_rejection(self, kind: str, reason: str) -> None:
        self._logged[kind] += 1
        n = self._logged[kind]
        if n <= LOG_FIRST or n % LOG_EVERY == 0:
            self.get_logger().warning(f"rejected ({kind} #{n}): {reason}")

    def parameter_rejected(self, reason: str) -> None:
        self.reject("other", reason)

    def parameter_changed(self, name: str, value: Any) -> None:
        self.get_logger().info(f"parameter {name} := {value}")
        if name == "status_period":
            self.destroy_timer(self._status_timer)
            self._status_timer = self.create_timer(value, self.publish_status)

    # ---- lifecycle ------------------------------------------------------------------------------------
    def finish(self, exit_code: int = 0) -> None:
        """Stop spinning (after `linger` seconds) and exit with `exit_code`."""
        if not self.finished:
            self.watchdog.arm(self.linger + SPIN_DOWN_TIMEOUT, exit_code, "leaving the spin loop")
        self.finished, self.exit_code = True, exit_code

    def fatal(self, message: str, exit_code: int = 2) -> None:
        """Log `message` as FATAL and finish with `exit_code` (a run that cannot go on, e.g. wrong-task
        demonstrations: the same message and exit code as at start-up)."""
        print(f"[FATAL] {message}", file=sys.stderr, flush=True)
        self.set_state("error")
        self.counters.last_error = message[:1000]
        self.finish(exit_code)

    def close(self) -> None:
        """Called once before the node is destroyed (normal exit, Ctrl-C or SIGTERM); subclasses save their
        final state first (`self.stopped` tells a stop from the end of the run)."""
        self.viz.close()


def main(node_factory: Callable[[], DacNode], args: list[str] | None = None) -> int:
    """Run one node until it finishes or is shut down; returns the process exit code. Meant as a process's
    entry point: once the node is closed, a watchdog ends the process should the rest of shutting down hang."""
    ros_environment()
    faulthandler.register(signal.SIGUSR1, all_threads=True)  # `kill -USR1 PID`: every thread's stack to stderr
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    node: DacNode | None = None
    executor = None
    code = 1  # an exception escaping below: Python exits with 1
    signals: list[int] = []

    def on_signal(signum, frame) -> None:
        if signals:  # the second one: stop now
            raise KeyboardInterrupt
        signals.append(signum)
        if node is not None:
            node.stopped = True

    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        try:
            node = node_factory()
            node.stopped = bool(signals)
        except ValueError as e:  # ParameterError, DemonstrationError, CheckpointError: cannot start
            print(f"[FATAL] {e}", file=sys.stderr, flush=True)
            code = 2
            return code
        executor = make_executor()
        executor.add_node(node)
        while rclpy.ok() and not node.finished and not node.stopped:
            executor.spin_once(timeout_sec=0.2)
        if node.stopped:
            node.get_logger().info(f"{signal.Signals(signals[0]).name if signals else 'stop'}: stopping")
            code = 0  # a requested stop is a clean exit; close() saves the node's state
            return code
        deadline = time.monotonic() + node.linger
        while rclpy.ok() and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        code = node.exit_code
        return code
    except (KeyboardInterrupt, ExternalShutdownException):
        code = 0
        return code
    finally:
        if node is not None:
            node.watchdog.disarm()
            try:
                node.stopped = node.stopped or bool(signals)
                node.close()
            finally:
                # left armed through interpreter exit: the executor, the node's DDS entities and rclpy go now
                node.watchdog.arm(TEARDOWN_TIMEOUT, code, "shutting down after close()")
                if executor is not None:
                    executor.remove_node(node)
                    executor.shutdown(timeout_sec=5.0)
                node.destroy_node()
        rclpy.try_shutdown()
        for s, handler in previous.items():
            signal.signal(s, handler)
