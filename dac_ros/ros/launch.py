"""Launch a DDS training run: the learner, actor and sim nodes as separate processes (what `ros2 launch`
would do), with the same parameters, one run id and one ROS_DOMAIN_ID; optionally a bag player that
streams the demonstrations. Stops every process cleanly on Ctrl-C/SIGTERM, or as soon as one dies (saying
which, why and with what exit code); once one node finished, the others get `grace` seconds to finish.

Usage (after `bash scripts/setup.sh && source scripts/env.sh`):
    ros2 launch dac_ros train task:=Hopper-v5 seed:=0 demos:=bags/hopper total_steps:=1000000
    dac-launch task:=InvertedPendulum-v5 algorithm:=sac total_steps:=5000 hidden:=[64,64]
Launch arguments (every other name:=value becomes `-p name:=value` on every node):
    run_id:=ID          default <task>_<algorithm>_s<seed>_<date>-<time>
    output:=DIR         default runs/<run_id>: results.csv, checkpoints/, logs/<node>.log, launch.json
    domain_id:=N        ROS_DOMAIN_ID of the run (default: $ROS_DOMAIN_ID, else one derived from run_id)
    bag:=PATH           stream this demonstration bag to the learner (`ros2 bag play PATH`) instead of demos:=
    params_file:=PATH   a ROS 2 parameters YAML for every node
    grace:=S            seconds the others get once one node finished (default 60)
    nodes:=LIST         the nodes to start (default learner,actor,sim)
    progress:=S         seconds between progress lines drawn from /dac/status (default 10; 0: none)
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
import zlib
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path

from dac_ros.config import RerunConfig, rerun_param

NODES = {"learner": "learner_node", "actor": "actor_node", "sim": "sim_node"}
"""Node name -> console script, in start order (the learner first: it publishes the initial policy)."""
LAUNCH_ARGS = {"run_id", "output", "domain_id", "bag", "params_file", "grace", "nodes", "progress"}
STOP_TIMEOUTS = (10.0, 5.0)
"""Seconds after SIGINT before SIGTERM, and after SIGTERM before SIGKILL."""


@dataclass
class Child:
    name: str
    cmd: list[str]
    essential: bool = True
    """A node of the run (its exit decides the run); False for helpers such as the bag player."""
    proc: subprocess.Popen | None = None
    tail: deque = field(default_factory=lambda: deque(maxlen=15))
    code: int | None = None
    reader: threading.Thread | None = None


def parse_args(argv: list[str]) -> tuple[dict[str, str], dict[str, str]]:
    """(launch arguments, node parameters) from name:=value items; ValueError for anything else."""
    launch, params = {}, {}
    for item in argv:
        if ":=" not in item:
            raise ValueError(f"argument {item!r}: expected name:=value")
        name, value = item.split(":=", 1)
        if not name:
            raise ValueError(f"argument {item!r}: empty name")
        (launch if name in LAUNCH_ARGS else params)[name] = value
    return launch, params


def default_domain(run_id: str) -> int:
    """A ROS_DOMAIN_ID in 1..100 derived from the run id (concurrent runs on one host stay apart)."""
    return zlib.crc32(run_id.encode()) % 100 + 1


def executable(name: str) -> str:
    """The venv's console script `name` (beside this interpreter), else the one on PATH."""
    local = Path(sys.executable).parent / name
    if local.exists():
        return str(local)
    found = shutil.which(name)
    if found is None:
        raise ValueError(f"{name}: not installed (run bash scripts/setup.sh)")
    return found


def describe_exit(code: int, stopped: bool = False) -> str:
    """'exit code -9 (killed by SIGKILL)', 'exit code 0 (finished)', ..."""
    if code < 0:
        try:
            return f"exit code {code} (killed by {signal.Signals(-code).name})"
        except ValueError:
            return f"exit code {code} (killed by signal {-code})"
    return f"exit code {code}" + ((" (clean shutdown)" if stopped else " (finished)") if code == 0 else "")


class Launcher:
    def __init__(self, argv: list[str]):
        launch, params = parse_args(argv)
        task, algorithm, seed = params.get("task", "Hopper-v5"), params.get("algorithm", "dac"), params.get("seed", "0")
        self.run_id = launch.get("run_id") or f"{task}_{algorithm}_s{seed}_{time.strftime('%Y%m%d-%H%M%S')}"
        self.output = Path(launch.get("output") or Path("runs") / self.run_id)
        if launch.get("bag") and params.get("demos"):
            raise ValueError("give bag:= (streamed) or demos:= (read by the learner), not both")
        params.setdefault("results", str(self.output / "results.csv"))
        params.setdefault("checkpoint_dir", str(self.output / "checkpoints"))
        params["run_id"] = self.run_id
        if self.output.name == self.run_id:  # Rerun part files into <output>/rerun (dac_ros.viz layout)
            params.setdefault(rerun_param("out_dir"), str(self.output.parent))
        self.rerun = RerunConfig.from_params(params).resolved()  # ValueError naming a bad rerun parameter
        self.grace = float(launch.get("grace", "60"))
        self.progress_period = float(launch.get("progress", "10"))
        self.monitor = None
        if "domain_id" in launch:
            self.domain = int(launch["domain_id"])
        elif os.environ.get("ROS_DOMAIN_ID"):
            self.domain = int(os.environ["ROS_DOMAIN_ID"])
        else:
            self.domain = default_domain(self.run_id)
        if not 0 <= self.domain <= 232:
            raise ValueError(f"domain_id {self.domain}: must be in 0..232")
        ros_args = ["--ros-args"]
        if "params_file" in launch:
            ros_args += ["--params-file", launch["params_file"]]
        for name, value in params.items():
            ros_args += ["-p", f"{name}:={value if value else repr('')}"]  # rcl cannot parse an empty value
        self.params = params
        wanted = [n.strip() for n in launch.get("nodes", ",".join(NODES)).split(",") if n.strip()]
        unknown = sorted(set(wanted) - set(NODES))
        if unknown:
            raise ValueError(f"nodes: unknown {unknown}; known: {', '.join(NODES)}")
        self.children = [Child(n, [executable(NODES[n]), *ros_args, "-r", f"__node:={n}"])
                         for n in NODES if n in wanted]
        if launch.get("bag"):
            self.children.append(Child("bag_player", [executable("ros2"), "bag", "play", launch["bag"], "--rate", "0",
                                                      "--topics", "/dac/demonstrations", "--wait-for-subscribers",
                                                      "1", "--linger", "5"], essential=False))
        self.stop_reason = ""
        self.stop_code = 0

    def env(self) -> dict[str, str]:
        env = dict(os.environ)
        env["ROS_DOMAIN_ID"] = str(self.domain)
        env.setdefault("AMENT_PREFIX_PATH", sys.prefix)
        env.setdefault("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp")
        env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
        env["PYTHONUNBUFFERED"] = "1"
        return env

    def log(self, text: str) -> None:
        print(f"[launch] {text}", flush=True)

    def start(self) -> None:
        logs = self.output / "logs"
        logs.mkdir(parents=True, exist_ok=True)
        (self.output / "launch.json").write_text(json.dumps(
            {"run_id": self.run_id, "domain_id": self.domain, "params": self.params,
             "commands": {c.name: c.cmd for c in self.children}}, indent=1))
        self.log(f"run {self.run_id}: ROS_DOMAIN_ID={self.domain}, output {self.output}")
        env = self.env()
        for child in self.children:
            child.proc = subprocess.Popen(child.cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=env,
                                          start_new_session=True, text=True, bufsize=1, errors="replace")
            child.reader = threading.Thread(target=self.relay, args=(child, logs / f"{child.name}.log"), daemon=True)
            child.reader.start()
            self.log(f"started {child.name} (pid {child.proc.pid})")
        if self.progress_period > 0 and any(c.name == "learner" for c in self.children):
            self.start_monitor()

    def start_monitor(self) -> None:
        """The progress line's source: a listener on the run's domain (none where rclpy cannot start)."""
        from dac_ros.config import RunConfig

        for name, value in self.env().items():
            if name in ("RMW_IMPLEMENTATION", "ROS_AUTOMATIC_DISCOVERY_RANGE", "AMENT_PREFIX_PATH"):
                os.environ.setdefault(name, value)
        total = int(self.params.get("total_steps", RunConfig.total_steps))
        try:
            from dac_ros.ros.progress import ProgressMonitor

            self.monitor = ProgressMonitor(self.domain, total)
        except Exception as e:  # progress is a convenience: the run goes on without it
            self.log(f"no progress line ({type(e).__name__}: {e})")
        self.progress_shown = (time.monotonic(), "")

    def show_progress(self) -> None:
        if self.monitor is None or time.monotonic() - self.progress_shown[0] < self.progress_period:
            return
        line = self.monitor.line()
        if line and line != self.progress_shown[1]:
            self.log(line)
        self.progress_shown = (time.monotonic(), line or self.progress_shown[1])

    def relay(self, child: Child, path: Path) -> None:
        """Copy a child's output to our stdout (prefixed) and to its log file."""
        with path.open("w") as f:
            for line in child.proc.stdout:
                child.tail.append(line.rstrip())
                f.write(line)
                f.flush()
                sys.stdout.write(f"[{child.name}] {line}")
                sys.stdout.flush()

    def request_stop(self, signum, frame) -> None:
        if not self.stop_reason:
            self.stop_reason = f"{signal.Signals(signum).name} received"
            self.stop_code = 128 + signum

    def supervise(self) -> int:
        finished_at = None
        while True:
            if self.stop_reason:
                return self.stop_all(self.stop_reason, self.stop_code)
            for child in self.children:
                if child.code is not None or child.proc.poll() is None:
                    continue
                child.code = child.proc.returncode
                if child.reader is not None:
                    child.reader.join(timeout=2)
                self.log(f"{child.name} exited with {describe_exit(child.code)}")
                if child.code != 0:
                    if not child.essential and child.name == "bag_player":
                        reason = (f"{child.name} failed ({describe_exit(child.code)}): the learner gets no "
                                  "demonstrations")
                    else:
                        reason = f"{child.name} died with {describe_exit(child.code)}"
                    self.show_tail(child)
                    return self.stop_all(reason, child.code if child.code > 0 else 128 - child.code)
                if child.essential and finished_at is None:
                    finished_at = time.monotonic()
            essential = [c for c in self.children if c.essential]
            if all(c.code is not None for c in essential):
                self.stop_all("", 0)  # helpers still running
                self.log("all nodes finished")
                return 0
            self.show_progress()
            if finished_at is not None and time.monotonic() - finished_at > self.grace:
                stuck = [c for c in essential if c.code is None]
                self.dump_stacks(stuck)
                waiting = ", ".join(c.name for c in stuck)
                return self.stop_all(f"{waiting} did not finish within {self.grace} s of the first node", 1)
            time.sleep(0.1)

    def dump_stacks(self, children: list[Child]) -> None:
        """SIGUSR1 to each: a node answers with every thread's Python stack on stderr, relayed into the log."""
        for c in children:
            self.log(f"{c.name} has not finished; its stacks (SIGUSR1) follow")
            try:
                os.kill(c.proc.pid, signal.SIGUSR1)
            except ProcessLookupError:
                pass
        time.sleep(1.0)

    def show_tail(self, child: Child) -> None:
        for line in list(child.tail)[-10:]:
            self.log(f"  {child.name}| {line}")

    def stop_all(self, reason: str, code: int) -> int:
        """SIGINT every running child, then SIGTERM, then SIGKILL, each after its timeout."""
        alive = [c for c in self.children if c.proc is not None and c.proc.poll() is None]
        if reason:
            self.log(f"stopping {', '.join(c.name for c in alive) or 'nothing'}: {reason}")
        for sig, timeout in ((signal.SIGINT, STOP_TIMEOUTS[0]), (signal.SIGTERM, STOP_TIMEOUTS[1]),
                             (signal.SIGKILL, 5.0)):
            for c in alive:
                if c.proc.poll() is None:
                    try:
                        os.killpg(c.proc.pid, sig)
                    except ProcessLookupError:
                        pass
            deadline = time.monotonic() + timeout
            while time.monotonic() < deadline and any(c.proc.poll() is None for c in alive):
                time.sleep(0.05)
            if all(c.proc.poll() is not None for c in alive):
                break
            self.log(f"{', '.join(c.name for c in alive if c.proc.poll() is None)} still running after "
                     f"{sig.name}; escalating")
        for c in alive:
            c.code = c.proc.returncode
            if c.reader is not None:
                c.reader.join(timeout=2)
            self.log(f"{c.name} stopped with {describe_exit(c.code, stopped=True)}")
        return code

    def report(self) -> None:
        if self.monitor is not None:
            line = self.monitor.line()
            self.monitor.close()
            if line:
                self.log(f"last progress: {line}")
        results, ckpt = Path(self.params["results"]), Path(self.params["checkpoint_dir"])
        self.log(f"results: {results}" + ("" if results.exists() else " (none written)"))
        self.log(f"checkpoints: {ckpt}" + ("" if ckpt.exists() else " (none written)"))
        self.log(f"logs: {self.output / 'logs'}")
        rrd = Path(self.rerun.out_dir) / self.run_id / "rerun"
        if rrd.exists():
            self.log(f"rerun: {rrd} (open with: rerun {rrd}/*.rrd)")


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv and argv[0] in ("-h", "--help"):
        print(__doc__)
        return 0
    try:
        launcher = Launcher(argv)
    except ValueError as e:
        print(f"dac-launch: {e}", file=sys.stderr)
        return 2
    signal.signal(signal.SIGINT, launcher.request_stop)
    signal.signal(signal.SIGTERM, launcher.request_stop)
    launcher.start()
    try:
        code = launcher.supervise()
    finally:
        launcher.report()
    return code


if __name__ == "__main__":
    sys.exit(main())
