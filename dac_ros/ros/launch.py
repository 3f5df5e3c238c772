"""Launch a DDS training run: the learner, actor and sim nodes as separate processes (what `ros2 launch`
would do), with the same parameters, one run id and one ROS_DOMAIN_ID; optionally a bag player that
streams the demonstrations. Stops every process cleanly on Ctrl-C/SIGTERM, or as soon as one dies (saying
which, why and with what exit code); once one node finished, the others get `grace` seconds to finish.
Each run claims its ROS domain and its output folder on this host (lock files held while the launcher
runs), so two runs started at once never share either; at the end every node's exit code and the
FATAL/ERROR lines it logged are reported, and a FATAL line or traceback makes the exit code non-zero.

Usage (after `bash scripts/setup.sh && source scripts/env.sh`):
    ros2 launch dac_ros train task:=Hopper-v5 seed:=0 demos:=bags/hopper total_steps:=1000000
    dac-launch task:=InvertedPendulum-v5 algorithm:=sac total_steps:=5000 hidden:=[64,64]
Launch arguments: `dac-launch --show-args` (the table LAUNCH_ARG_DOCS below); every other name:=value is a
node parameter, given as `-p name:=value` to every node (`learner_node --help` lists them).
Exit code: 0 when every node finished cleanly; a node's own code (128+signal when killed) when it died; 1 when a
node logged FATAL or a traceback (even if it then exited 0), did not finish within grace, or did not stop
cleanly when asked; 130 (SIGINT) or 143 (SIGTERM) when interrupted and every node stopped cleanly; 2 for bad
launch arguments or a domain or output folder in use.
"""

from __future__ import annotations

import fcntl
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
import zlib
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from dac_ros.config import RerunConfig, rerun_param, user_task
from dac_ros.tasks import TASKS, TEST_TASKS, is_user_task, set_task_config

if TYPE_CHECKING:
    from dac_ros.ros.progress import ProgressMonitor

NODES = {"learner": "learner_node", "actor": "actor_node", "sim": "sim_node"}
"""Node name -> console script, in start order (the learner first: it publishes the initial policy)."""
LAUNCH_ARG_DOCS: dict[str, tuple[str, str]] = {
    "run_id": (
        "<task>_<algorithm>_s<seed>_<date>-<time>",
        "id of the run; the default gets -2, -3, ... while that folder exists",
    ),
    "output": (
        "runs/<run_id>",
        "results.csv, checkpoints/, logs/<node>.log, launch.json (one launcher at a time: "
        "a second one for the same folder is refused)",
    ),
    "domain_id": (
        "$ROS_DOMAIN_ID, else a free one",
        "ROS_DOMAIN_ID of the run, first trying the one derived from "
        "run_id; refused when another run on this host holds it",
    ),
    "discovery": (
        "$ROS_AUTOMATIC_DISCOVERY_RANGE, else localhost",
        "ROS_AUTOMATIC_DISCOVERY_RANGE: localhost, subnet, off or system_default",
    ),
    "peers": ("$ROS_STATIC_PEERS", "ROS_STATIC_PEERS, hosts or addresses (';' or ',' between them)"),
    "bag": ("none", "stream this demonstration bag to the learner (dac-bag play PATH) instead of demos:="),
    "params_file": ("none", "a ROS 2 parameters YAML for every node"),
    "grace": ("60", "seconds the others get once one node finished"),
    "nodes": ("learner,actor,sim", "the nodes to start"),
    "actors": (
        "1",
        "sim/actor pairs feeding the one learner: actor, sim, then actor1, sim1, ... with -p pair:=i "
        "(their own observation/action topics, actor id actor<i>, seed + i * 15485863); 1..64",
    ),
    "progress": ("10", "seconds between progress lines drawn from /dac/progress, one at each new phase too (0: none)"),
    "task_config": (
        "<module>.yaml beside the module",
        "the hyperparameter YAML of a task of your own (task:=module:callable or another Gymnasium id; "
        "docs/tasks.md), for every node ($DAC_TASK_CONFIG)",
    ),
    "robot": (
        "none",
        "a robot YAML (docs/robot.md): the robot bridge takes the sim's place, free-running at the "
        "YAML's rate_hz, task:= from the YAML; with standin: true the stand-in robot starts too",
    ),
}
"""The launcher's own arguments: name -> (default, what it does); `--show-args` and `--help` print this table."""
LAUNCH_ARGS = set(LAUNCH_ARG_DOCS)
STOP_TIMEOUTS = (10.0, 5.0)
"""Seconds after SIGINT before SIGTERM, and after SIGTERM before SIGKILL."""
DOMAINS = range(1, 101)
"""The domains a launcher picks from (ids up to 101 keep Fast DDS's ports out of Linux's ephemeral range)."""
DOMAIN_LOCKS_ENV = "DAC_ROS_DOMAIN_LOCKS"
"""Overrides the per-host folder of domain lock files (default <tmp>/dac_ros_domains, as tests/conftest.py)."""
DISCOVERY_RANGES = ("LOCALHOST", "SUBNET", "OFF", "SYSTEM_DEFAULT")
OUTPUT_LOCK = "launch.lock"
"""The lock file in a run's output folder, held by the launcher that writes into it (its pid in launch.json)."""
PROBLEM = re.compile(r"^(?:\x1b\[[0-9;]*m)*(?:\[(FATAL|ERROR)\]|(Traceback) \(most recent call last\))")
"""A relayed line that reports a failure: an rcutils FATAL/ERROR log line (colour codes allowed) or a traceback."""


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
    fatal: int = 0
    """FATAL lines and tracebacks in its output."""
    errors: int = 0
    """ERROR lines in its output."""
    first_problem: str = ""
    first_problem_at: float = 0.0
    """time.monotonic() of first_problem."""
    first_problem_after_stop: bool = False
    """first_problem came after the launcher asked the node to stop (no problem came before)."""
    stopped: bool = False
    """Stopped by the launcher (rather than exiting on its own)."""
    stop_asked_at: float | None = None
    """When the launcher first signalled it to stop."""
    sigint_pending: bool = False
    """A SIGINT is due but the process still ignores SIGINT (it is starting): sent once it catches it."""

    @property
    def popen(self) -> subprocess.Popen:
        """Its process: the launcher watches and stops only children it started."""
        if self.proc is None:
            raise RuntimeError(f"{self.name} was not started")
        return self.proc

    def scan(self, line: str) -> None:
        m = PROBLEM.match(line)
        if m is None:
            return
        if m.group(1) == "ERROR":
            self.errors += 1
        else:
            self.fatal += 1
        after_stop = self.stop_asked_at is not None
        if not self.first_problem or (self.first_problem_after_stop and not after_stop):
            self.first_problem, self.first_problem_at = line.strip(), time.monotonic()
            self.first_problem_after_stop = after_stop

    def error_line(self) -> str:
        """What this process said went wrong: its first FATAL/ERROR line or traceback, else (it failed) its last
        line of output ('dac-bag: error: ...')."""
        if self.first_problem:
            return self.first_problem
        if self.code not in (0, None):
            return next((line.strip() for line in reversed(self.tail) if line.strip()), "")
        return ""


def stop_with_parent() -> None:
    """In a child before exec (Linux): SIGTERM when the launcher dies, even by SIGKILL, so no node of a
    killed launcher stays behind in a domain that no lock holds any more. Elsewhere: nothing."""
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def parse_args(argv: list[str]) -> tuple[dict[str, str], dict[str, str]]:
    """(launch arguments, node parameters) from name:=value items; ValueError for anything else."""
    launch: dict[str, str] = {}
    params: dict[str, str] = {}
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


def domain_lock_dir() -> Path:
    return Path(os.environ.get(DOMAIN_LOCKS_ENV) or Path(tempfile.gettempdir()) / "dac_ros_domains")


def lock_holder(path: Path) -> int | None:
    """The pid holding a flock on `path` (from /proc/locks; None if unknown or not held)."""
    try:
        st = path.stat()
        locks = Path("/proc/locks").read_text()
    except OSError:
        return None
    same_inode = None
    for line in locks.splitlines():
        fields = line.split()
        if len(fields) > 5 and fields[1] == "FLOCK" and fields[4].isdigit():
            dev_ino = fields[5].split(":")
            if len(dev_ino) == 3 and dev_ino[2] == str(st.st_ino):
                if (int(dev_ino[0], 16), int(dev_ino[1], 16)) == (os.major(st.st_dev), os.minor(st.st_dev)):
                    return int(fields[4])
                same_inode = int(fields[4])  # overlay file systems may list another device number
    return same_inode


def ancestors() -> set[int]:
    """The pids of this process's parent, its parent, ... (Linux /proc)."""
    found, pid = set(), os.getppid()
    while pid > 1 and pid not in found:
        found.add(pid)
        try:
            stat = Path(f"/proc/{pid}/stat").read_text()
            pid = int(stat.rsplit(")", 1)[1].split()[1])
        except (OSError, ValueError, IndexError):
            break
    return found


def describe_holder(path: Path, pid: int | None) -> str:
    """'run R (launcher pid P, output O)' from the lock's .json beside it, else 'pid P (its command line)'."""
    if pid is None:
        return "another process"
    try:
        info = json.loads(path.with_suffix(".json").read_text())
        if info.get("pid") == pid:
            return f"run {info['run_id']} (launcher pid {pid}, output {info['output']})"
    except (OSError, ValueError, KeyError, AttributeError):
        pass
    try:
        cmdline = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace").strip()
    except OSError:
        cmdline = ""
    return f"pid {pid}" + (f" ({cmdline[:200]})" if cmdline else "")


def try_lock(path: Path) -> int | None:
    """A file descriptor holding an exclusive flock on `path` (created if need be), or None when another open
    file holds it. The lock lasts until the descriptor is closed or this process ends."""
    try:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
        try:
            os.fchmod(fd, 0o666)  # other users' launchers share the folder
        except OSError:
            pass
    except PermissionError:  # another user's lock file: a read-only descriptor locks as well
        fd = os.open(path, os.O_RDONLY)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        os.close(fd)
        return None
    return fd


def claim_domain(explicit: int | None, preferred: int, source: str = "domain_id") -> tuple[int, int]:
    """(domain, descriptor of its held lock file `<domain_lock_dir()>/<N>.lock`).

    `explicit`: that domain or a ValueError naming the run (or process) that holds it; a lock held by one of
    this process's ancestors counts as ours (a test or script that reserved the domain and started us in it;
    tests/conftest.py does). Otherwise the first free one of DOMAINS from `preferred` on."""
    folder = domain_lock_dir()
    folder.mkdir(parents=True, exist_ok=True)
    try:
        os.chmod(folder, 0o1777)  # like /tmp: every user's launchers claim here, nobody removes others' files
    except OSError:
        pass
    if explicit is not None:
        path = folder / f"{explicit}.lock"
        fd = try_lock(path)
        if fd is not None:
            return explicit, fd
        holder = lock_holder(path)
        if holder is not None and holder in ancestors():
            return explicit, os.open(path, os.O_RDONLY)  # reserved for us by whoever started us
        raise ValueError(
            f"{source} {explicit}: ROS domain in use on this host by {describe_holder(path, holder)} "
            f"(lock {path}); two runs in one domain disturb each other: choose another domain_id:=, "
            "or leave it out to get a free one"
        )
    start = DOMAINS.index(preferred) if preferred in DOMAINS else 0
    for k in range(len(DOMAINS)):
        domain = DOMAINS[(start + k) % len(DOMAINS)]
        fd = try_lock(folder / f"{domain}.lock")
        if fd is not None:
            return domain, fd
    raise ValueError(
        f"no free ROS domain in {DOMAINS.start}..{DOMAINS.stop - 1} on this host (every one is "
        f"claimed under {folder}); give domain_id:= explicitly"
    )


def discovery_range(launch: dict[str, str]) -> tuple[str, str]:
    """(ROS_AUTOMATIC_DISCOVERY_RANGE value, where it came from); ValueError for an unknown one."""
    if "discovery" in launch:
        value, source = launch["discovery"], "discovery:="
    elif os.environ.get("ROS_AUTOMATIC_DISCOVERY_RANGE"):
        value, source = os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"], "$ROS_AUTOMATIC_DISCOVERY_RANGE"
    else:
        return "LOCALHOST", "default"
    if value.strip().upper() not in DISCOVERY_RANGES:
        raise ValueError(f"{source} {value!r}: expected one of {', '.join(r.lower() for r in DISCOVERY_RANGES)}")
    return value.strip().upper(), source


def static_peers(launch: dict[str, str]) -> str | None:
    """ROS_STATIC_PEERS for the nodes ('a;b'), "" for none, None to leave the environment's as it is."""
    if "peers" not in launch:
        return None
    peers = [p.strip() for p in re.split(r"[;,]", launch["peers"]) if p.strip()]
    if any(c.isspace() for p in peers for c in p):
        raise ValueError(f"peers:={launch['peers']!r}: expected host names or addresses separated by ';' or ','")
    return ";".join(peers)


def timestamp() -> str:
    """The <date>-<time> of a default run id."""
    return time.strftime("%Y%m%d-%H%M%S")


def parse_domain(value: str, source: str) -> int:
    try:
        domain = int(value)
    except ValueError:
        raise ValueError(f"{source} {value!r}: expected an integer ROS domain id in 0..232") from None
    if not 0 <= domain <= 232:
        raise ValueError(f"{source} {domain}: must be in 0..232")
    return domain


def parse_seconds(value: str, source: str) -> float:
    try:
        seconds = float(value)
    except ValueError:
        raise ValueError(f"{source}{value!r}: expected a number of seconds") from None
    if not 0 <= seconds < float("inf"):
        raise ValueError(f"{source}{value!r}: expected a number of seconds >= 0")
    return seconds


def sigint_disposition(pid: int) -> str | None:
    """'ignored', 'caught' or 'default': what process `pid` does with SIGINT now (Linux /proc/PID/status
    SigIgn/SigCgt); None where that cannot be read."""
    try:
        status = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return None
    masks = dict(line.split(":", 1) for line in status.splitlines() if line.startswith(("SigIgn:", "SigCgt:")))
    try:
        bit = 1 << (signal.SIGINT - 1)
        if int(masks["SigIgn"].strip(), 16) & bit:
            return "ignored"
        return "caught" if int(masks["SigCgt"].strip(), 16) & bit else "default"
    except (KeyError, ValueError):
        return None


def start_child() -> None:
    """In a child before exec: stop with the launcher (`stop_with_parent`), and start with SIGINT ignored, so
    an interrupt cannot land in the middle of its imports (a KeyboardInterrupt inside `import torch` is a
    traceback that says nothing of the run). A node catches SIGINT from its first line of main()
    (dac_ros.ros.node_main), and the launcher sends its SIGINT once the node catches it
    (`Launcher.interrupt`)."""
    stop_with_parent()
    signal.signal(signal.SIGINT, signal.SIG_IGN)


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
        """Parses and checks the arguments; claims nothing (`claim()` takes the domain and the output folder)."""
        launch, params = parse_args(argv)
        self.launch, self.given = launch, params
        self.robot = robot_config(launch, params) if launch.get("robot") else None
        task, algorithm, seed = params.get("task", "Hopper-v5"), params.get("algorithm", "dac"), params.get("seed", "0")
        if "task_config" in launch:  # before any check reads the task: the nodes inherit it ($DAC_TASK_CONFIG)
            if task in TASKS or task in TEST_TASKS:
                raise ValueError(
                    f"task_config:={launch['task_config']}: task:={task} is a registered task "
                    f"(config.py); a task YAML is for a task of your own (module:callable or another "
                    f"Gymnasium id)"
                )
            set_task_config(launch["task_config"])
        task = task.replace(":", ".")  # (in the default run id)
        self.default_run_id = not launch.get("run_id") and not launch.get("output")
        """Both run id and output folder default: claim() may add -2, -3, ... to the run id."""
        if launch.get("bag") and params.get("demos"):
            raise ValueError("give bag:= (streamed) or demos:= (read by the learner), not both")
        self.grace = parse_seconds(launch.get("grace", "60"), "grace:=")
        self.progress_period = parse_seconds(launch.get("progress", "10"), "progress:=")
        self.monitor: ProgressMonitor | None = None
        self.explicit_domain: tuple[int, str] | None = None
        """(domain, where it came from) when given by domain_id:= or $ROS_DOMAIN_ID."""
        if "domain_id" in launch:
            self.explicit_domain = (parse_domain(launch["domain_id"], "domain_id:="), "domain_id")
        elif os.environ.get("ROS_DOMAIN_ID"):
            self.explicit_domain = (parse_domain(os.environ["ROS_DOMAIN_ID"], "$ROS_DOMAIN_ID"), "$ROS_DOMAIN_ID")
        self.discovery, self.discovery_source = discovery_range(launch)
        self.peers = static_peers(launch)
        wanted = [n.strip() for n in launch.get("nodes", ",".join(NODES)).split(",") if n.strip()]
        unknown = sorted(set(wanted) - set(NODES))
        if unknown:
            raise ValueError(f"nodes: unknown {unknown}; known: {', '.join(NODES)}")
        self.wanted = wanted
        try:
            self.actors = int(launch.get("actors", "1"))
        except ValueError:
            self.actors = 0
        if not 1 <= self.actors <= 64:
            raise ValueError(f"actors:={launch['actors']!r}: expected a number of sim/actor pairs in 1..64")
        self.configure(launch.get("run_id") or f"{task}_{algorithm}_s{seed}_{timestamp()}")
        self.locks: list[int] = []
        """Descriptors of the held lock files (domain, output folder)."""
        self.stop_reason = ""
        self.stop_code = 0

    def configure(self, run_id: str) -> None:
        """The run id, output folder, node parameters and command lines (again when claim() renames the run)."""
        self.run_id = run_id
        self.output = Path(self.launch.get("output") or Path("runs") / run_id)
        params = dict(self.given)
        params.setdefault("results", str(self.output / "results.csv"))
        task = params.get("task", "Hopper-v5")
        self.no_checkpoints = ""
        if self.robot is None and "sim" in self.wanted and _snapshot_free(task):
            if params.get("checkpoint_dir"):  # (dac-train's rule: --checkpoint-dir refused, else none)
                raise ValueError(
                    f"checkpoint_dir:={params['checkpoint_dir']}: task {task} is not a MuJoCo environment (no "
                    f"qpos/qvel state), so the sim cannot be checkpointed; leave it out"
                )
            params["checkpoint_dir"] = ""
            self.no_checkpoints = f"task {task} is not a MuJoCo environment, so no checkpoints"
        params.setdefault("checkpoint_dir", str(self.output / "checkpoints"))
        params.setdefault("train_stats", str(self.output / "train_stats.csv"))
        params["run_id"] = run_id
        if self.output.name == run_id:  # Rerun part files into <output>/rerun (dac_ros.viz layout)
            params.setdefault(rerun_param("out_dir"), str(self.output.parent))
        self.rerun = RerunConfig.from_params(params).resolved()  # ValueError naming a bad rerun parameter
        self.domain = self.explicit_domain[0] if self.explicit_domain else default_domain(run_id)
        """The run's domain: provisional until claim()."""
        ros_args = ["--ros-args"]
        if "params_file" in self.launch:
            ros_args += ["--params-file", self.launch["params_file"]]
        for name, value in params.items():
            ros_args += ["-p", f"{name}:={value if value else repr('')}"]  # rcl cannot parse an empty value
        self.params = params
        self.children = [
            Child(n, [executable(NODES[n]), *ros_args, "-r", f"__node:={n}"]) for n in NODES if n in self.wanted
        ]
        if self.robot is not None:  # the bridge in the sim's place (nodes:=...,sim selects it), the stand-in first
            self.children = [c for c in self.children if c.name != "sim"]
            if "sim" in self.wanted:
                self.children.append(
                    Child(
                        "bridge",
                        [
                            executable("robot_bridge"),
                            *ros_args,
                            "-p",
                            f"robot:={self.launch['robot']}",
                            "-r",
                            "__node:=bridge",
                        ],
                    )
                )
            if self.robot.standin is not None:
                s = self.robot.standin
                self.children.insert(
                    0,
                    Child(
                        "robot",
                        [
                            executable("standin_robot"),
                            "--ros-args",
                            "-p",
                            f"task:={self.robot.task}",
                            "-p",
                            f"rate_hz:={s.rate_hz}",
                            "-p",
                            f"seed:={s.seed}",
                            "-p",
                            f"controller:={self.robot.action.controller}",
                        ],
                        essential=False,
                    ),
                )
        for i in range(1, self.actors):  # pairs 1..N-1 after pair 0 (actor before sim, as above)
            self.children += [
                Child(f"{n}{i}", [executable(NODES[n]), *ros_args, "-p", f"pair:={i}", "-r", f"__node:={n}{i}"])
                for n in ("actor", "sim")
                if n in self.wanted
            ]
        if self.launch.get("bag"):
            self.children.append(
                Child(
                    "bag_player",
                    [
                        executable("dac-bag"),
                        "play",
                        self.launch["bag"],
                        "--rate",
                        "0",
                        "--topics",
                        "/dac/demonstrations",
                        "--wait-for-subscribers",
                        "1",
                        "--linger",
                        "5",
                    ],
                    essential=False,
                )
            )

    def preflight(self) -> None:
        """The cheap checks, before any lock, folder or node (dac_ros.ros.preflight): every parameter as the nodes
        will read it (the params file's and the command line's), then the demonstrations (demos:= or bag:=: read
        in full, schema, task, dimensions). ValueError with the one line to print."""
        from dac_ros.ros import preflight, schema

        values: dict = {}
        if "params_file" in self.launch:
            for node in self.wanted:
                values.update(schema.read_params_file(self.launch["params_file"], node))
        values.update({name: schema.ros_value(text) for name, text in self.params.items()})
        self.run = schema.check_parameters(values)
        if is_user_task(self.run.task):
            self.log(user_task(self.run.task).describe())
        if self.no_checkpoints:
            self.log(self.no_checkpoints)
        self.demo_transitions = 0
        demos, source = (self.launch["bag"], "bag:=") if self.launch.get("bag") else (self.run.demos, "demos:=")
        if demos and "learner" in self.wanted:
            t = time.monotonic()
            summary, self.demo_transitions = preflight.check_demos(
                demos, self.run.task, self.run.demo_trajectories, source
            )
            self.log(f"demonstrations {summary} (checked in {time.monotonic() - t:.1f} s)")

    def check_outputs(self) -> None:
        """After claim(): every folder the nodes write into is writable, the checkpoints' with free space for a
        checkpoint of this run (dac_ros.ros.preflight.check_outputs)."""
        from dac_ros.ros.preflight import check_outputs

        check_outputs(self.run, self.params, self.demo_transitions)

    def claim(self) -> None:
        """Takes this host's locks on the run's output folder and ROS domain, held until release() or exit.

        The default run id gets -2, -3, ... while its folder exists (another run of the same second, or
        one before it); a given run_id:=/output:= keeps its folder (a restart resumes there), and a second
        launcher for a folder in use is refused, naming the run that holds it. The domain: the given one
        (refused when another run holds it) or the first free one from the run id's derived one on."""
        from dac_ros.ros.preflight import check_folder

        if self.default_run_id:
            base, k = self.run_id, 1
            while True:
                try:
                    self.output.mkdir(parents=True)
                    break
                except FileExistsError:
                    k += 1
                    self.configure(f"{base}-{k}")
                except OSError:
                    break  # check_folder says why, in one line
        check_folder(self.output, "output")  # created, writable, MIN_FREE free; ValueError naming the folder
        lock = self.output / OUTPUT_LOCK
        try:
            fd = try_lock(lock)
        except OSError as e:
            raise ValueError(f"output {self.output}: cannot create its lock file {lock} ({e.strerror or e})") from None
        if fd is None:
            raise ValueError(
                f"output {self.output}: in use by {describe_holder(lock, lock_holder(lock))} "
                f"(lock {lock}); one launcher writes into a run's folder at a time: wait for it to "
                "end, or give another run_id:= or output:="
            )
        self.locks.append(fd)
        explicit, source = self.explicit_domain or (None, "domain_id")
        self.domain, fd = claim_domain(explicit, self.domain, source)
        self.locks.append(fd)
        info = json.dumps(
            {"run_id": self.run_id, "pid": os.getpid(), "output": str(self.output), "domain_id": self.domain}
        )
        try:  # describe_holder's source (advisory: it names a pid that holds the lock); start() writes launch.json
            (domain_lock_dir() / f"{self.domain}.json").write_text(info)
        except OSError:
            pass

    def release(self) -> None:
        for fd in self.locks:
            os.close(fd)
        self.locks = []

    def env(self) -> dict[str, str]:
        env = dict(os.environ)
        env["ROS_DOMAIN_ID"] = str(self.domain)
        env.setdefault("AMENT_PREFIX_PATH", sys.prefix)
        env.setdefault("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp")
        env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = self.discovery
        if self.peers is not None:
            env["ROS_STATIC_PEERS"] = self.peers
        env.pop("ROS_LOCALHOST_ONLY", None)  # deprecated in Jazzy; where set it would override the range
        env["PYTHONUNBUFFERED"] = "1"
        return env

    def log(self, text: str) -> None:
        print(f"[launch] {text}", flush=True)

    def start(self) -> None:
        logs = self.output / "logs"
        logs.mkdir(parents=True, exist_ok=True)
        (self.output / "launch.json").write_text(
            json.dumps(
                {
                    "run_id": self.run_id,
                    "pid": os.getpid(),
                    "output": str(self.output),
                    "domain_id": self.domain,
                    "discovery": self.discovery,
                    "static_peers": env_peers if (env_peers := self.env().get("ROS_STATIC_PEERS")) else "",
                    "params": self.params,
                    "commands": {c.name: c.cmd for c in self.children},
                },
                indent=1,
            )
        )
        peers = self.env().get("ROS_STATIC_PEERS")
        self.log(
            f"run {self.run_id}: ROS_DOMAIN_ID={self.domain}, output {self.output}, discovery "
            f"{self.discovery}" + (f", static peers {peers}" if peers else "")
        )
        env = self.env()
        for child in self.children:
            child.proc = subprocess.Popen(
                child.cmd,
                stdout=subprocess.PIPE,
                stderr=subprocess.STDOUT,
                env=env,
                start_new_session=True,
                text=True,
                bufsize=1,
                errors="replace",
                preexec_fn=start_child,
            )
            child.reader = threading.Thread(target=self.relay, args=(child, logs / f"{child.name}.log"), daemon=True)
            child.reader.start()
            self.log(f"started {child.name} (pid {child.proc.pid})")
        if self.progress_period > 0 and any(c.name == "learner" for c in self.children):
            self.start_monitor()

    def start_monitor(self) -> None:
        """The progress line's source: a listener on the run's domain (none where rclpy cannot start)."""
        from dac_ros.config import RunConfig

        env = self.env()
        for name in ("RMW_IMPLEMENTATION", "AMENT_PREFIX_PATH"):
            os.environ.setdefault(name, env[name])
        for name in ("ROS_AUTOMATIC_DISCOVERY_RANGE", "ROS_STATIC_PEERS"):  # the monitor sees what the nodes see
            if name in env:
                os.environ[name] = env[name]
        os.environ.pop("ROS_LOCALHOST_ONLY", None)
        total = int(self.params.get("total_steps", RunConfig.total_steps))
        try:
            from dac_ros.ros.progress import ProgressMonitor

            self.monitor = ProgressMonitor(self.domain, total)
        except Exception as e:  # progress is a convenience: the run goes on without it
            self.log(f"no progress line ({type(e).__name__}: {e})")
        self.progress_shown = (-float("inf"), "")
        self.progress_phase = ""

    def show_progress(self) -> None:
        """The progress line: at once, at each new phase of the learner's, and every progress:= seconds."""
        if self.monitor is None:
            return
        phase = self.monitor.phase
        if phase == self.progress_phase and time.monotonic() - self.progress_shown[0] < self.progress_period:
            return
        self.progress_phase = phase
        line = self.monitor.line()
        if line and line != self.progress_shown[1]:
            self.log(line)
        self.progress_shown = (time.monotonic(), line or self.progress_shown[1])

    def relay(self, child: Child, path: Path) -> None:
        """Copy a child's output to our stdout (prefixed) and to its log file."""
        stdout = child.popen.stdout
        if stdout is None:  # (started with stdout=PIPE)
            return
        with path.open("w") as f:
            for line in stdout:
                child.tail.append(line.rstrip())
                child.scan(line)
                f.write(line)
                f.flush()
                sys.stdout.write(f"[{child.name}] {line}")
                sys.stdout.flush()

    def request_stop(self, signum, frame) -> None:
        if not self.stop_reason:
            self.stop_reason = f"{signal.Signals(signum).name} received"
            self.stop_code = 128 + signum

    def supervise(self) -> int:
        """Runs the nodes to the end; the launcher's exit code (see the module's docstring)."""
        return self.verdict(self.watch())

    def verdict(self, code: int) -> int:
        """`watch()`'s code, made to say what the nodes' output says: a finished (0) or interrupted
        (128+signal) run whose essential nodes logged FATAL or a traceback, or did not stop cleanly, is 1.
        A node that died keeps its own code."""
        interrupted = code == self.stop_code and self.stop_code != 0
        if code != 0 and not interrupted:
            return code
        bad = [c.name for c in self.children if c.essential and (c.fatal or (c.code not in (0, None)))]
        if bad:
            self.log(
                f"exit code 1: {', '.join(bad)} logged FATAL or a traceback, or did not stop cleanly"
                + (f" (after {self.stop_reason})" if interrupted else "")
            )
            return 1
        return code

    def watch(self) -> int:
        finished_at = None
        while True:
            if self.stop_reason:
                return self.stop_all(self.stop_reason, self.stop_code)
            for child in self.children:
                if child.code is not None or child.popen.poll() is None:
                    continue
                child.code = child.popen.returncode
                if child.reader is not None:
                    child.reader.join(timeout=2)
                self.log(f"{child.name} exited with {describe_exit(child.code)}")
                if child.code != 0:
                    if not child.essential and child.name == "bag_player":
                        reason = (
                            f"{child.name} failed ({describe_exit(child.code)}): the learner gets no demonstrations"
                        )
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
                os.kill(c.popen.pid, signal.SIGUSR1)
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
        now = time.monotonic()
        for c in alive:
            if c.stop_asked_at is None:
                c.stop_asked_at = now
        for sig, timeout in (
            (signal.SIGINT, STOP_TIMEOUTS[0]),
            (signal.SIGTERM, STOP_TIMEOUTS[1]),
            (signal.SIGKILL, 5.0),
        ):
            for c in alive:
                if c.popen.poll() is None:
                    if sig == signal.SIGINT:
                        self.interrupt(c)
                        continue
                    c.sigint_pending = False
                    try:
                        os.killpg(c.popen.pid, sig)
                    except ProcessLookupError:
                        pass
            deadline = time.monotonic() + timeout
            while time.monotonic() < deadline and any(c.popen.poll() is None for c in alive):
                for c in alive:
                    if c.sigint_pending and c.popen.poll() is None:
                        self.interrupt(c)
                time.sleep(0.05)
            if all(c.popen.poll() is not None for c in alive):
                break
            self.log(
                f"{', '.join(c.name for c in alive if c.popen.poll() is None)} still running after "
                f"{sig.name}; escalating"
            )
        for c in alive:
            c.code, c.stopped = c.popen.returncode, True
            if c.reader is not None:
                c.reader.join(timeout=2)
            self.log(f"{c.name} stopped with {describe_exit(c.code, stopped=True)}")
        return code

    def interrupt(self, child: Child) -> None:
        """SIGINT to the child process itself (its own workers are its to stop), or, while it still ignores SIGINT
        (started so, `start_child`: it is importing), as soon as it catches it."""
        if sigint_disposition(child.popen.pid) == "ignored":
            child.sigint_pending = True
            return
        child.sigint_pending = False
        try:
            os.kill(child.popen.pid, signal.SIGINT)
        except ProcessLookupError:
            pass

    def first_error(self) -> tuple[str, str] | None:
        """(process, line) of the run's first real error: the earliest problem logged before the launcher asked
        anyone to stop, else what the process whose failure stopped the run said; not the lines that the
        launcher's own stop caused."""
        before = [c for c in self.children if c.first_problem and not c.first_problem_after_stop]
        if before:
            c = min(before, key=lambda c: c.first_problem_at)
            return c.name, c.first_problem
        failed = [c for c in self.children if c.code not in (0, None) and not c.stopped]
        for c in failed:
            if c.error_line():
                return c.name, c.error_line()
        return None

    def report(self) -> None:
        for c in self.children:
            state = (
                "not started"
                if c.proc is None
                else "still running"
                if c.code is None
                else describe_exit(c.code, c.stopped)
            )
            problems = "no FATAL/ERROR lines"
            if c.fatal or c.errors:
                problems = (
                    f"logged {c.fatal + c.errors} fatal/error line(s) ({c.fatal} FATAL or traceback, "
                    f"{c.errors} ERROR), the first"
                    + (" (after it was asked to stop)" if c.first_problem_after_stop else "")
                    + f": {c.first_problem}"
                )
            elif c.error_line():
                problems = f"no FATAL/ERROR lines; its last line: {c.error_line()}"
            self.log(f"{c.name}: {state}; {problems}")
        if self.monitor is not None:
            line = self.monitor.line()
            self.monitor.close()
            if line:
                self.log(f"last progress: {line}")
        results = Path(self.params["results"])
        self.log(f"results: {results}" + ("" if results.exists() else " (none written)"))
        if self.params["checkpoint_dir"]:
            ckpt = Path(self.params["checkpoint_dir"])
            self.log(f"checkpoints: {ckpt}" + ("" if ckpt.exists() else " (none written)"))
        else:
            self.log(f"checkpoints: none ({self.no_checkpoints or 'checkpoint_dir is empty'})")
        if self.params.get("train_stats"):
            stats = Path(self.params["train_stats"])
            self.log(f"learner statistics: {stats}" + ("" if stats.exists() else " (none written)"))
        self.log(f"logs: {self.output / 'logs'}")
        rrd = Path(self.rerun.out_dir) / self.run_id / "rerun"
        if rrd.exists():
            self.log(f"rerun: {rrd} (open with: rerun {rrd}/*.rrd)")
        first = self.first_error()
        if first is not None:
            self.log(f"first error: {first[0]}: {first[1]}")


def robot_config(launch: dict[str, str], params: dict[str, str]):
    """robot:= (docs/robot.md): the checked YAML; the run's task from it and free-running mode (ValueError for a
    task:= or mode:= that disagrees, or a fleet)."""
    from dac_ros.robot import load_config

    cfg = load_config(launch["robot"])
    if params.setdefault("task", cfg.task) != cfg.task:
        raise ValueError(f"task:={params['task']}: the robot config {launch['robot']} is for {cfg.task}")
    if params.setdefault("mode", "free") != "free":
        raise ValueError(f"mode:={params['mode']}: a robot runs free-running (mode:=free)")
    if launch.get("actors", "1") != "1":
        raise ValueError("actors:= with robot:=: one robot bridge per run")
    return cfg


def _snapshot_free(task: str) -> bool:
    """Whether `task` (a registered one or a user's, its entry point and YAML checked first) is not a MuJoCo
    environment, so the sim keeps no checkpoint of it (False for an unknown task: its own check names it)."""
    from dac_ros.envs import checkpointable
    from dac_ros.tasks import TASKS, TEST_TASKS

    if is_user_task(task):
        return bool(user_task(task)) and not checkpointable(task)
    return (task in TASKS or task in TEST_TASKS) and not checkpointable(task)


def show_args() -> str:
    """The launch arguments, as `ros2 launch ... --show-args` lists a launch file's."""
    import textwrap

    lines = ["Arguments (pass arguments as '<name>:=<value>'):", ""]
    for name, (default, text) in LAUNCH_ARG_DOCS.items():
        lines.append(f"    '{name}':")
        lines += textwrap.wrap(text, 100, initial_indent="        ", subsequent_indent="        ")
        lines += [f"        (default: '{default}')", ""]
    lines += [
        "    Any other '<name>:=<value>' is a node parameter, given to every node as -p <name>:=<value>",
        "    (learner_node --help, sim_node --help and actor_node --help list them, with ranges and defaults).",
        "",
    ]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if any(a in ("-h", "--help") for a in argv):
        print(__doc__ + "\n" + show_args())
        return 0
    if any(a in ("-s", "--show-args", "--show-arguments") for a in argv):
        print(show_args())
        return 0
    launcher = None
    try:
        launcher = Launcher(argv)
        launcher.preflight()
        launcher.claim()
        launcher.check_outputs()
    except ValueError as e:
        if launcher is not None:
            launcher.release()
        print(f"dac-launch: {e}", file=sys.stderr)
        return 2
    try:
        signal.signal(signal.SIGINT, launcher.request_stop)
        signal.signal(signal.SIGTERM, launcher.request_stop)
        launcher.start()
        try:
            code = launcher.supervise()
        finally:
            launcher.report()
        launcher.log(f"exit code {code}")
        return code
    finally:
        launcher.release()


if __name__ == "__main__":
    sys.exit(main())
