"""Shared fixtures. For the real-DDS tests (tests/test_ros_*.py): a ROS_DOMAIN_ID of its own per test
(reserved with a lock file, so concurrent test runs on one host never share a domain), nodes started as
separate processes (the venv's console scripts) and always killed at teardown, and an in-test rclpy probe
node in the same domain."""

from __future__ import annotations

import fcntl
import os
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

os.environ.setdefault("DAC_COMPILE", "0")
"""Eager updates by default in the tests and the nodes they start (AlgoConfig.compile's default is on): a cold
compile costs 30-70 s per algorithm instance. The compiled path has its own tests (test_compiled.py, the compiled
lockstep-over-DDS test), which set compile explicitly."""

ROOT = Path(__file__).resolve().parent.parent
VENV_BIN = Path(sys.executable).parent
DOMAINS = range(1, 101)
LOCK_DIR = Path(tempfile.gettempdir()) / "dac_ros_domains"


@pytest.fixture
def domain_id(monkeypatch) -> Iterator[int]:
    """A ROS_DOMAIN_ID (1..100) no other test on this host holds; set in the environment for children."""
    LOCK_DIR.mkdir(exist_ok=True)
    start = (os.getpid() * 37 + time.monotonic_ns()) % len(DOMAINS)
    for k in range(len(DOMAINS)):
        domain = DOMAINS[(start + k) % len(DOMAINS)]
        f = open(LOCK_DIR / f"{domain}.lock", "w")
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            f.close()
            continue
        monkeypatch.setenv("ROS_DOMAIN_ID", str(domain))
        monkeypatch.setenv("AMENT_PREFIX_PATH", os.environ.get("AMENT_PREFIX_PATH") or sys.prefix)
        monkeypatch.setenv("RMW_IMPLEMENTATION", os.environ.get("RMW_IMPLEMENTATION") or "rmw_fastrtps_cpp")
        monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
        try:
            yield domain
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)
            f.close()
        return
    pytest.fail("no free ROS_DOMAIN_ID in 1..100 (too many concurrent DDS tests on this host?)")


def ros_value(value) -> str:
    """A Python value as a `-p name:=value` string (YAML, as rcl parses it)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, list | tuple):
        return "[" + ",".join(ros_value(v) for v in value) + "]"
    return str(value)


class NodeProcess:
    """One node (a venv console script) in its own process group; output to a log file."""

    def __init__(
        self, executable: str, params: dict, log: Path, name: str | None = None, extra: list[str] | None = None
    ):
        self.executable, self.params, self.log_path, self.name = executable, params, log, name or executable
        self.cmd = [str(VENV_BIN / executable), *(extra or []), "--ros-args"]
        for k, v in params.items():
            self.cmd += ["-p", f"{k}:={ros_value(v)}"]
        if name:
            self.cmd += ["-r", f"__node:={name}"]
        self.proc: subprocess.Popen | None = None

    def start(self) -> NodeProcess:
        self._log = open(self.log_path, "a")
        env = dict(os.environ, PYTHONUNBUFFERED="1", RCUTILS_COLORIZED_OUTPUT="0")
        self.proc = subprocess.Popen(
            self.cmd, stdout=self._log, stderr=subprocess.STDOUT, env=env, start_new_session=True
        )
        return self

    @property
    def pid(self) -> int:
        return self.proc.pid

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def wait(self, timeout: float) -> int:
        """Exit code, waiting up to `timeout` s (fails the test, with the log, if still running)."""
        try:
            return self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            pytest.fail(f"{self.name} still running after {timeout} s; log:\n{self.log()[-3000:]}")

    def kill(self, sig: int = signal.SIGKILL) -> None:
        if self.alive():
            try:
                os.killpg(self.proc.pid, sig)
            except ProcessLookupError:
                pass

    def stop(self) -> None:
        """SIGINT, then SIGKILL after 5 s."""
        if self.alive():
            self.kill(signal.SIGINT)
            try:
                self.proc.wait(5)
            except subprocess.TimeoutExpired:
                self.kill(signal.SIGKILL)
                self.proc.wait(5)
        if hasattr(self, "_log"):
            self._log.close()

    def log(self) -> str:
        return self.log_path.read_text() if self.log_path.exists() else ""


@pytest.fixture
def nodes(domain_id, tmp_path) -> Iterator[Callable[..., NodeProcess]]:
    """Factory: nodes("sim_node", params, name=...) starts a node; every one is stopped at teardown."""
    started: list[NodeProcess] = []

    def start(executable: str, params: dict, name: str | None = None, extra: list[str] | None = None):
        label = name or executable
        proc = NodeProcess(executable, params, tmp_path / f"{label}.{len(started)}.log", name, extra).start()
        started.append(proc)
        return proc

    yield start
    for proc in started:
        proc.stop()


class Probe:
    """An rclpy node inside the test, in the test's domain, with its own context and executor."""

    def __init__(self, domain: int):
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor

        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain)
        self.node = rclpy.create_node("test_probe", context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def spin(self, seconds: float) -> None:
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=min(0.05, max(0.0, deadline - time.monotonic())))

    def spin_until(
        self,
        predicate: Callable[[], bool],
        timeout: float,
        what: str = "condition",
        on_timeout: Callable[[], str] | None = None,
    ) -> None:
        """Spin until `predicate()`; fail the test naming `what` after `timeout` s."""
        deadline = time.monotonic() + timeout
        while not predicate():
            if time.monotonic() > deadline:
                detail = on_timeout() if on_timeout else ""
                pytest.fail(f"timed out after {timeout} s waiting for {what}\n{detail}")
            self.executor.spin_once(timeout_sec=0.05)

    def wait_exit(self, proc: subprocess.Popen, timeout: float, what: str, log: Path) -> int:
        """Spin until `proc` exits (its exit code); after `timeout` s kill its process group and fail naming
        `what`, with the end of `log`."""
        try:
            self.spin_until(lambda: proc.poll() is not None, timeout, what, lambda: log.read_text()[-4000:])
        finally:
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait(5)
        return proc.returncode

    def run(
        self, command: list[str], log: Path, timeout: float, what: str = "the command to finish"
    ) -> tuple[int, str]:
        """Run `command` (a session of its own, output to `log`) to its end while spinning: (exit code, output)."""
        with open(log, "w") as f:
            proc = subprocess.Popen(command, stdout=f, stderr=subprocess.STDOUT, start_new_session=True)
            code = self.wait_exit(proc, timeout, what, log)
        return code, log.read_text()

    def close(self) -> None:
        import rclpy

        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


@pytest.fixture
def probe(domain_id) -> Iterator[Probe]:
    p = Probe(domain_id)
    yield p
    p.close()


@pytest.fixture
def one_torch_thread():
    """Small networks: one torch thread is fastest (and leaves the CPU to others); restored after the test.
    Modules use it with `pytestmark = pytest.mark.usefixtures("one_torch_thread")`."""
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)
