"""A `ros2` command for this venv (no ros2cli wheel exists): the subcommands the project needs.

    ros2 run PKG EXECUTABLE [args...]        a console script of the Python package PKG
    ros2 launch dac_ros train [name:=value]  the training launcher (dac_ros.ros.launch)
    ros2 bag record|play|info ...            the bag tools (dac_ros.ros.bag_cli)
    ros2 topic list [-t]                     topics seen on the graph (with types)
    ros2 topic echo TOPIC [--once] [--count N] [--full]   print messages (QoS from dac_ros.ros.topics)
    ros2 topic info TOPIC [-v]               its type, publishers and subscribers (-v: their nodes and QoS)
    ros2 topic hz TOPIC [--window N] [--duration S]   message rate, printed every second
    ros2 node list                           nodes seen on the graph
    ros2 param list NODE | get NODE NAME     a running node's parameters (its parameter services)
    ros2 interface show dac_msgs/msg/TYPE    a message definition (.msg file)
    ros2 pkg executables [PKG]               what `ros2 run` can start

Any other command or verb needs a full ROS 2 install (ros2cli); the shim says so in one line, exit 2.

A real ROS 2 `ros2` (ros2cli, e.g. an apt-installed Jazzy) is never shadowed: when one is on PATH (after this
venv's bin), or under /opt/ros/<distro>/bin (jazzy first; its setup.bash is sourced), every command is
handed to it unchanged. DAC_ROS2_SHIM=1 keeps this shim's own commands even then; `dac-launch` and
`dac-bag` are the launcher and bag tools under names no ROS 2 install uses.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.metadata as md
import os
import shutil
import signal
import sys
import time
from pathlib import Path

RUNNABLE = ("sim_node", "learner_node", "dac_ros")
"""Packages listed by `ros2 pkg executables` (any installed distribution can be named in `ros2 run`)."""
LAUNCH_FILES = {"train": "dac_ros.ros.launch"}
ROS_ROOT = Path("/opt/ros")
"""Where apt installs ROS 2 distributions: /opt/ros/<distro>/bin/ros2 beside /opt/ros/<distro>/setup.bash."""
FORCE_SHIM = "DAC_ROS2_SHIM"
"""Environment variable: 1 keeps this shim's own commands even where a real ros2 is installed."""
SHIM_MARKER = b"dac_ros.ros.cli"
"""Bytes in a `ros2` console script of this project (any venv's): such a ros2 is a shim, not ros2cli."""


def _is_real_ros2(path: Path) -> bool:
    """An executable file named ros2 that is not a console script of this shim."""
    if not (path.is_file() and os.access(path, os.X_OK)):
        return False
    try:
        with path.open("rb") as f:
            return SHIM_MARKER not in f.read(4096)
    except OSError:
        return False


def real_ros2(search_path: str | None = None) -> list[str] | None:
    """The command that runs a real ROS 2 `ros2`, or None where there is none.

    The first `ros2` on `search_path` (default $PATH) that is not this shim; else /opt/ros/<distro>/bin/ros2
    (jazzy, the release of the wheels, before the others), run after sourcing that distro's setup.bash
    (an apt install not sourced in this shell cannot import ros2cli otherwise)."""
    search_path = os.environ.get("PATH", "") if search_path is None else search_path
    for folder in search_path.split(os.pathsep):
        candidate = Path(folder or ".") / "ros2"
        if _is_real_ros2(candidate):
            return [str(candidate)]
    installs = sorted(ROS_ROOT.glob("*/bin/ros2"), key=lambda p: (p.parts[-3] != "jazzy", p.parts[-3]))
    for candidate in installs:
        setup = candidate.parent.parent / "setup.bash"
        if _is_real_ros2(candidate) and setup.is_file():
            # source with no positional arguments (setup scripts may read them), then exec ros2 with ours
            script = 'setup=$1; shift; args=("$@"); set --; source "$setup" && exec "${args[@]}"'
            return [shutil.which("bash") or "/bin/bash", "-c", script, "ros2", str(setup), str(candidate)]
    return None


def _console_scripts(package: str) -> dict[str, md.EntryPoint]:
    try:
        dist = md.distribution(package)
    except md.PackageNotFoundError:
        raise SystemExit(f"ros2 run: package '{package}' not found (packages: {', '.join(RUNNABLE)})") from None
    return {e.name: e for e in dist.entry_points if e.group == "console_scripts"}


def cmd_run(argv: list[str]) -> int:
    if len(argv) < 2:
        print("usage: ros2 run PKG EXECUTABLE [args...]", file=sys.stderr)
        return 2
    package, name, rest = argv[0], argv[1], argv[2:]
    scripts = _console_scripts(package)
    if name not in scripts:
        print(
            f"ros2 run: no executable '{name}' in package '{package}' (has: {', '.join(sorted(scripts))})",
            file=sys.stderr,
        )
        return 2
    sys.argv = [name, *rest]

    def starting(signum, frame) -> None:  # Ctrl-C during the imports: no KeyboardInterrupt inside `import torch`
        print(
            f"ros2 run: {signal.Signals(signum).name} while {name} was starting; stopped", file=sys.stderr, flush=True
        )
        sys.stdout.flush()
        os._exit(0)

    previous = signal.signal(signal.SIGINT, starting)
    try:
        entry = scripts[name].load()
    finally:
        signal.signal(signal.SIGINT, previous)
    return _exit_code(entry())


def cmd_launch(argv: list[str]) -> int:
    if len(argv) < 2 or argv[0] != "dac_ros" or argv[1] not in LAUNCH_FILES:
        print(f"usage: ros2 launch dac_ros {{{','.join(LAUNCH_FILES)}}} [name:=value ...]", file=sys.stderr)
        return 2
    return importlib.import_module(LAUNCH_FILES[argv[1]]).main(argv[2:])


def cmd_bag(argv: list[str]) -> int:
    from dac_ros.ros import bag_cli

    return bag_cli.main(argv, prog="ros2 bag")


def cmd_pkg(argv: list[str]) -> int:
    if not argv or argv[0] != "executables":
        print("usage: ros2 pkg executables [PKG]", file=sys.stderr)
        return 2
    for package in argv[1:] or RUNNABLE:
        for name in sorted(_console_scripts(package)):
            print(f"{package} {name}")
    return 0


FULL_ROS2 = (
    "needs a full ROS 2 install (ros2cli: apt install ros-jazzy-ros2cli, then source "
    "/opt/ros/jazzy/setup.bash); this venv's ros2 shim has: "
    + ", ".join(["run", "launch", "bag", "topic", "node", "param", "interface", "pkg"])
)


class _Parser(argparse.ArgumentParser):
    """argparse whose unknown verbs and arguments are one line: what, and that a full ROS 2 has the rest."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: {message}; {FULL_ROS2 if 'invalid choice' in message else 'see --help'}\n")


class _Graph:
    """An rclpy node in the current domain for the graph commands; closed with the context."""

    def __init__(self, name: str):
        import rclpy

        from dac_ros.ros.node_main import ros_environment

        ros_environment()
        self.rclpy = rclpy
        rclpy.init()
        self.node = rclpy.create_node(name, start_parameter_services=False)

    def spin(self, seconds: float, until=None) -> None:
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline and not (until and until()):
            self.rclpy.spin_once(self.node, timeout_sec=0.05)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.node.destroy_node()
        self.rclpy.try_shutdown()
        return exc[0] is KeyboardInterrupt  # Ctrl-C ends a command quietly


def _full_name(node: str) -> str:
    return node if node.startswith("/") else "/" + node


def cmd_node(argv: list[str]) -> int:
    p = _Parser(prog="ros2 node")
    sub = p.add_subparsers(dest="verb", required=True)
    ls = sub.add_parser("list")
    ls.add_argument(
        "--wait",
        type=float,
        default=3.0,
        help="seconds of discovery at most: until a node is seen, then 0.5 s more (default 3.0)",
    )
    a = p.parse_args(argv)
    with _Graph("ros2_node") as g:
        g.spin(a.wait, lambda: len(g.node.get_node_names_and_namespaces()) > 1)
        g.spin(0.5)
        for name, ns in sorted(g.node.get_node_names_and_namespaces()):
            if name != "ros2_node":
                print(f"{ns.rstrip('/')}/{name}")
    return 0


def cmd_param(argv: list[str]) -> int:
    p = _Parser(prog="ros2 param")
    sub = p.add_subparsers(dest="verb", required=True)
    ls = sub.add_parser("list")
    ls.add_argument("node")
    get = sub.add_parser("get")
    get.add_argument("node")
    get.add_argument("name")
    for q in (ls, get):
        q.add_argument("--timeout", type=float, default=5.0, help="seconds to wait for the node (default 5.0)")
    a = p.parse_args(argv)
    from rcl_interfaces.srv import GetParameters, ListParameters
    from rclpy.parameter import parameter_value_to_python

    node = _full_name(a.node)
    srv_type, srv = (ListParameters, "list_parameters") if a.verb == "list" else (GetParameters, "get_parameters")
    with _Graph("ros2_param") as g:
        client = g.node.create_client(srv_type, f"{node}/{srv}")
        g.spin(a.timeout, client.service_is_ready)
        if not client.service_is_ready():
            print(
                f"ros2 param {a.verb}: node {node} not found (no {node}/{srv} service within {a.timeout:g} s; "
                "is ROS_DOMAIN_ID the node's?)",
                file=sys.stderr,
            )
            return 1
        request = srv_type.Request()
        if a.verb == "get":
            request.names = [a.name]
        future = client.call_async(request)
        g.spin(a.timeout, future.done)
        if not future.done():
            print(f"ros2 param {a.verb}: {node} did not answer within {a.timeout:g} s", file=sys.stderr)
            return 1
        result = future.result()
        if a.verb == "list":
            for name in sorted(result.result.names):
                print(f"  {name}")
            return 0
        if not result.values or result.values[0].type == 0:  # PARAMETER_NOT_SET
            print(f"ros2 param get: {node} has no parameter {a.name!r}", file=sys.stderr)
            return 1
        value = parameter_value_to_python(result.values[0])
        print(f"{a.name}: {list(value) if isinstance(value, tuple | list) or hasattr(value, 'tolist') else value!r}")
        return 0


def cmd_interface(argv: list[str]) -> int:
    p = _Parser(prog="ros2 interface")
    sub = p.add_subparsers(dest="verb", required=True)
    show = sub.add_parser("show")
    show.add_argument("type", help="pkg/msg/Type, e.g. dac_msgs/msg/Status")
    a = p.parse_args(argv)
    from dac_ros.bags.errors import UnknownMessageTypeError
    from dac_ros.bags.schema import find_msg_file

    try:
        sys.stdout.write(find_msg_file(a.type).read_text())
    except UnknownMessageTypeError as e:
        print(f"ros2 interface show: {e}", file=sys.stderr)
        return 1
    return 0


def cmd_topic(argv: list[str]) -> int:
    p = _Parser(prog="ros2 topic")
    sub = p.add_subparsers(dest="verb", required=True)
    info = sub.add_parser("info")
    info.add_argument("topic")
    info.add_argument("-v", "--verbose", action="store_true", help="each endpoint's node and QoS")
    info.add_argument(
        "--wait", type=float, default=3.0, help="seconds of discovery at most, until an endpoint is seen (default 3.0)"
    )
    hz = sub.add_parser("hz")
    hz.add_argument("topic")
    hz.add_argument(
        "--window", "-w", type=int, default=10000, help="messages the rate is averaged over (default 10000)"
    )
    hz.add_argument("--duration", type=float, default=0.0, help="stop after this many seconds (default 0: at Ctrl-C)")
    ls = sub.add_parser("list")
    ls.add_argument("-t", "--show-types", action="store_true")
    ls.add_argument("--wait", type=float, default=1.0, help="seconds of discovery before listing")
    echo = sub.add_parser("echo")
    echo.add_argument("topic")
    echo.add_argument("--once", action="store_true")
    echo.add_argument("--count", type=int, default=0)
    echo.add_argument("--full", action="store_true", help="print arrays in full")
    a = p.parse_args(argv)
    if a.verb == "info":
        return topic_info(a)
    if a.verb == "hz":
        return topic_hz(a)

    import rclpy

    from dac_ros.ros import topics
    from dac_ros.ros.node_main import ros_environment

    ros_environment()
    rclpy.init()
    node = rclpy.create_node("ros2_topic")
    try:
        if a.verb == "list":
            deadline = time.monotonic() + a.wait
            while time.monotonic() < deadline:
                rclpy.spin_once(node, timeout_sec=0.1)
            for name, types in sorted(node.get_topic_names_and_types()):
                print(f"{name} [{', '.join(types)}]" if a.show_types else name)
            return 0
        type_name = topics.TYPES.get(a.topic)
        deadline = time.monotonic() + 5.0
        while type_name is None and time.monotonic() < deadline:
            rclpy.spin_once(node, timeout_sec=0.1)
            type_name = next((t[0] for n, t in node.get_topic_names_and_types() if n == a.topic), None)
        if type_name is None:
            print(f"ros2 topic echo: no publisher of {a.topic} seen (and not a dac topic)", file=sys.stderr)
            return 1
        pkg, ns, cls = type_name.split("/")
        msg_cls = getattr(importlib.import_module(f"{pkg}.{ns}"), cls)
        limit = 1 if a.once else a.count
        seen = [0]

        def on_message(msg) -> None:
            print(format_message(msg, full=a.full) + "\n---", flush=True)
            seen[0] += 1

        node.create_subscription(msg_cls, a.topic, on_message, topics.QOS.get(a.topic, topics.STEP_QOS))
        while rclpy.ok() and (limit == 0 or seen[0] < limit):
            rclpy.spin_once(node, timeout_sec=0.1)
        return 0
    except KeyboardInterrupt:
        return 0
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


def _topic_type(g: _Graph, topic: str, wait: float) -> str | None:
    from dac_ros.ros import topics

    def seen() -> str | None:
        return next((t[0] for n, t in g.node.get_topic_names_and_types() if n == topic), None)

    g.spin(wait, lambda: seen() is not None and g.node.count_publishers(topic) + g.node.count_subscribers(topic) > 0)
    return seen() or topics.TYPES.get(topic)


def topic_info(a) -> int:
    with _Graph("ros2_topic") as g:
        type_name = _topic_type(g, a.topic, a.wait)
        g.spin(0.3)  # the other endpoints of a topic just seen
        pubs, subs = g.node.get_publishers_info_by_topic(a.topic), g.node.get_subscriptions_info_by_topic(a.topic)
        if type_name is None and not pubs and not subs:
            print(f"ros2 topic info: unknown topic {a.topic} (not seen within {a.wait:g} s)", file=sys.stderr)
            return 1
        print(f"Type: {type_name}")
        for label, endpoints in (("Publisher", pubs), ("Subscription", subs)):
            print(f"{label} count: {len(endpoints)}")
            if a.verbose:
                for e in endpoints:
                    q = e.qos_profile
                    print(
                        f"  node {e.node_namespace.rstrip('/')}/{e.node_name}: {q.reliability.name}, "
                        f"{q.durability.name}"
                    )  # discovery carries no history or depth
    return 0


def topic_hz(a) -> int:
    import importlib as _importlib
    from collections import deque

    from dac_ros.ros import topics

    with _Graph("ros2_topic") as g:
        type_name = _topic_type(g, a.topic, 5.0)
        if type_name is None:
            print(f"ros2 topic hz: no publisher of {a.topic} seen (and not a dac topic)", file=sys.stderr)
            return 1
        pkg, ns, cls = type_name.split("/")
        msg_cls = getattr(_importlib.import_module(f"{pkg}.{ns}"), cls)
        times: deque[float] = deque(maxlen=max(2, a.window))
        g.node.create_subscription(
            msg_cls, a.topic, lambda m: times.append(time.monotonic()), topics.QOS.get(a.topic, topics.STEP_QOS)
        )
        start = shown = time.monotonic()
        while a.duration <= 0 or time.monotonic() - start < a.duration:
            g.spin(0.1)
            if time.monotonic() - shown >= 1.0:
                shown = time.monotonic()
                if len(times) >= 2:
                    gaps = [t1 - t0 for t0, t1 in zip(times, list(times)[1:])]
                    mean = sum(gaps) / len(gaps)
                    print(
                        f"average rate: {1.0 / mean:.3f}\n\tmin: {min(gaps):.3f}s max: {max(gaps):.3f}s "
                        f"window: {len(times)}",
                        flush=True,
                    )
                else:
                    print("no new messages", flush=True)
    return 0


def format_message(msg, indent: str = "", full: bool = False) -> str:
    """A message as YAML-like text; long arrays shortened unless `full`."""
    lines = []
    for name in msg.get_fields_and_field_types():
        value = getattr(msg, name)
        if hasattr(value, "get_fields_and_field_types"):
            lines.append(f"{indent}{name}:\n{format_message(value, indent + '  ', full)}")
            continue
        if not isinstance(value, str | bytes) and hasattr(value, "__len__"):
            items = list(value)
            if not full and len(items) > 8:
                value = f"[{', '.join(f'{v:.6g}' for v in items[:6])}, ... ({len(items)} values)]"
            else:
                value = "[" + ", ".join(f"{v:.6g}" if isinstance(v, float) else str(v) for v in items) + "]"
        elif isinstance(value, str) and len(value) > 200 and not full:
            value = repr(value[:200] + "...")
        elif isinstance(value, str):
            value = repr(value)
        lines.append(f"{indent}{name}: {value}")
    return "\n".join(lines)


def _exit_code(result) -> int:
    return result if isinstance(result, int) else 0


COMMANDS = {
    "run": cmd_run,
    "launch": cmd_launch,
    "bag": cmd_bag,
    "topic": cmd_topic,
    "node": cmd_node,
    "param": cmd_param,
    "interface": cmd_interface,
    "pkg": cmd_pkg,
}


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    real = None if os.environ.get(FORCE_SHIM) == "1" else real_ros2()
    if real is not None:  # an installed ROS 2 serves every command; this shim must not hide it
        sys.stdout.flush()
        sys.stderr.flush()
        os.execv(real[0], [*real, *argv])
    if not argv or argv[0] in ("-h", "--help"):
        print(__doc__, file=sys.stdout if argv else sys.stderr)
        return 0 if argv else 2
    if argv[0] not in COMMANDS:
        print(f"ros2 {argv[0]}: {FULL_ROS2}", file=sys.stderr)
        return 2
    try:
        return COMMANDS[argv[0]](argv[1:])
    except BrokenPipeError:  # `ros2 param list /learner | head`: the reader has gone
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0


if __name__ == "__main__":
    sys.exit(main())
