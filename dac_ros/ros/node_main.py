"""What every node shares: the base class (parameters, Status, counted rejections) and main(): rclpy.init,
spin until the node is finished or stopped (Ctrl-C, SIGTERM), a clean shutdown either way.

SIGINT and SIGTERM only set a flag (rclpy's own handlers are off): the callback running then completes, so
the node is never interrupted inside an update, and `close()` saves a consistent final state. A second
signal raises KeyboardInterrupt at once (the user insists). A signal while the node is still being built
(resuming, compiling, loading demonstrations) stops it at once, with exit code 0: nothing is saved yet.

Before rclpy starts, main() reads the command line itself (`dac_ros.ros.schema`): `-h`/`--help` prints
the node's parameters with their types, ranges and defaults and exits 0; an unknown argument, an unknown
`-p` name, a bad value or a missing params file is one `[FATAL]` line and exit code 2; the learner checks its
demonstrations and the learner and sim their output folders (`dac_ros.ros.preflight`), so none of these is
found only after a compile."""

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

from dac_ros.config import RunConfig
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
NODE_NAMES = {"learner_node.learner": "learner", "sim_node.sim": "sim", "sim_node.actor": "actor"}
"""The module of a node's factory -> the node's default name (its params-file section; which checks it makes)."""


class _StopWhileStarting(KeyboardInterrupt):
    """SIGINT/SIGTERM while the node is being built: it ends there (nothing to save)."""


def command_line(node_factory: Callable[[], DacNode], argv: list[str]) -> int | None:
    """What main() does before rclpy: --help (0), or the checks of the command line, the parameters, the
    demonstrations (learner) and the output folders (learner, sim), each failure one [FATAL] line (2).
    None: go on."""
    from dac_ros.ros import preflight, schema

    module = getattr(node_factory, "__module__", "")
    default_name = NODE_NAMES.get(module, "")
    prog = os.path.basename(sys.argv[0]) if sys.argv and sys.argv[0] else default_name or "node"
    settings = getattr(sys.modules.get(module), "SETTINGS", None)
    try:
        args = schema.parse_ros_args(argv, prog)
        node = args.node_name(default_name)
        values = schema.command_line_values(args, node)
        if args.help:
            task = values.get("task", RunConfig.task)
            algorithm = values.get("algorithm", RunConfig.algorithm)
            summary = (sys.modules.get(module).__doc__ or "").strip().split("\n\n")[0] if module in sys.modules else ""
            try:
                text = schema.node_help(prog, list(settings or schema.NODE_SPECS), task, algorithm, summary)
            except ValueError:  # an unknown task or algorithm: the defaults' help, and the reason
                text = schema.node_help(prog, list(settings or schema.NODE_SPECS), summary=summary)
            sys.stdout.write(text)
            return 0
        run = schema.check_parameters(values)
        if default_name == "learner":
            count = 0
            if run.demos:
                _, count = preflight.check_demos(run.demos, run.task, run.demo_trajectories, "parameter demos: ")
            preflight.check_outputs(run, values, count)
        elif default_name == "sim":
            for name, folder in preflight.output_folders(values).items():
                preflight.check_folder(folder, f"parameter {name}:")
    except ValueError as e:
        print(f"[FATAL] {e}", file=sys.stderr, flush=True)
        return 2
    return None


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
        _fields_ = [
            ("sival_int", ctypes.c_int),
            ("_sival_pad", ctypes.c_int),
            ("signo", ctypes.c_int),
            ("notify", ctypes.c_int),
            ("function", ctypes.c_void_p),
            ("attribute", ctypes.c_void_p),
            ("_pad", ctypes.c_int * 8),
        ]

    class _ITimerSpec(ctypes.Structure):
        _fields_ = [
            ("interval_sec", ctypes.c_long),
            ("interval_nsec", ctypes.c_long),
            ("value_sec", ctypes.c_long),
            ("value_nsec", ctypes.c_long),
        ]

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
        event = self._SigEvent(
            sival_int=code, notify=self.SIGEV_THREAD, function=ctypes.cast(self.libc._exit, ctypes.c_void_p).value
        )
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
        if self.timer_id is not None and self.libc is not None:  # (a timer only exists where libc is)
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
            print(
                f"[WARN] {what} did not end within {seconds:g} s; exiting with code {code}; stacks:",
                file=sys.stderr,
                flush=True,
            )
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
        self.params = NodeParameters(
            self, [*settings, *RERUN], on_rejected=self.parameter_rejected, on_change=self.parameter_changed
        )
        from dac_ros.viz import make_logger

        self.viz = make_logger(
            {k: self.params[k] for k in ("run_id", *RERUN) if k in self.params.values}, node=self.get_name()
        )  # as renamed: sim1 of a fleet writes sim1.rrd
        """This node's part of the run's Rerun recording (dac_ros.viz.RunLogger; sink 'none': no-ops)."""
        self.run_id = self.params["run_id"] if "run_id" in self.params.values else ""
        self.incarnation = 0
        """Learner: its start time in ms (Status, PolicyWeights, TrainerAck); 0 for the other nodes."""
        self.stopped = False
        """Set by SIGINT/SIGTERM: the node stops after the running callback and close() saves its state."""
        self.status_pub = self.create_publisher(Status, STATUS, STATUS_QOS)
        self._status_timer = self.create_timer(self.params["status_period"], self.publish_status)
        self.get_logger().info(
            f"{self.params.run.algorithm} on {self.params.run.task}, seed {self.params.run.seed}"
            + (f", run {self.run_id}" if self.run_id else "")
        )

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
    def wait_for_all_acked(self, publishers, seconds: float) -> None:
        """Reliable publishers: wait (at most `seconds` each) until every reader has every message."""
        from rclpy.duration import Duration

        for pub in publishers:
            pub.wait_for_all_acked(Duration(seconds=seconds))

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


def _stopped_while_starting(e: _StopWhileStarting) -> int:
    name = signal.Signals(e.args[0]).name if e.args else "signal"
    print(
        f"[INFO] {name} while starting: stopped before the node was up (nothing to save)", file=sys.stderr, flush=True
    )
    return 0


def main(node_factory: Callable[[], DacNode], args: list[str] | None = None) -> int:
    """Run one node until it finishes or is shut down; returns the process exit code. Meant as a process's
    entry point: once the node is closed, a watchdog ends the process should the rest of shutting down hang."""
    node: DacNode | None = None
    executor = None
    code = 1  # an exception escaping below: Python exits with 1
    signals: list[int] = []
    starting = [True]

    def on_signal(signum, frame) -> None:
        if signals:  # the second one: stop now
            raise KeyboardInterrupt
        signals.append(signum)
        if node is not None:
            node.stopped = True
        elif starting[0]:
            raise _StopWhileStarting(signum)

    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        early = command_line(node_factory, list((sys.argv if args is None else args)[1:]))
    except _StopWhileStarting as e:
        early = _stopped_while_starting(e)
    if early is not None:
        for s, handler in previous.items():
            signal.signal(s, handler)
        return early
    ros_environment()
    faulthandler.register(signal.SIGUSR1, all_threads=True)  # `kill -USR1 PID`: every thread's stack to stderr
    try:
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    except _StopWhileStarting as e:
        return _stopped_while_starting(e)
    try:
        try:
            node = node_factory()
            starting[0] = False
            node.stopped = bool(signals)
        except _StopWhileStarting as e:
            starting[0] = False
            code = _stopped_while_starting(e)
            return code
        except ValueError as e:  # ParameterError, DemonstrationError, CheckpointError: cannot start
            starting[0] = False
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
