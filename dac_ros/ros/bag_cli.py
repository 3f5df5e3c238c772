"""`dac-bag` (also `ros2 bag`): record, play and inspect rosbag2 MCAP bags without the ROS 2 CLI, which has
no PyPI wheels. The bag format is dac_ros.bags; docs/bags.md documents layout, commands and errors.

    dac-bag info BAG                       topics, counts, duration; trajectories and returns of demos
    dac-bag play BAG --rate 0 --linger 60  publish (reliable + transient_local + keep_all), then the end
                                           marker dac_msgs/Status(node=bag_player, state=done) on /dac/status
    dac-bag record -o DIR /dac/transitions record live topics until Ctrl-C, --max-messages or --duration
    dac-bag import BAG --robot R.yaml -o D a bag of a robot's standard topics -> demonstrations (docs/robot.md)

Exit status: 0 ok, 1 a bad bag or a failed command (the message says which file and what), 2 usage.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import threading
import time
from pathlib import Path

from dac_ros import bags

PLAYER_NODE = "bag_player"
"""Default node name of the player, and Status.node of its end marker (dac_ros.ros.topics.DEMOS_DONE_NODE)."""


class _Stop:
    """SIGINT/SIGTERM set a flag the loops poll, so a recording is always finalised."""

    def __init__(self):
        self.event = threading.Event()
        self.signal = None

    def install(self) -> None:
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, self._handler)

    def _handler(self, signum, frame) -> None:
        self.signal = signal.Signals(signum).name
        self.event.set()

    def __bool__(self) -> bool:
        return self.event.is_set()


def _init_ros(stop: _Stop):
    import rclpy
    from rclpy.signals import SignalHandlerOptions

    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    stop.install()
    return rclpy


def _err(prog: str, msg: str) -> int:
    print(f"{prog}: error: {msg}", file=sys.stderr)
    return 1


# ---- info ------------------------------------------------------------------------------------------------


def _check(bag: str, task: str | None) -> dict:
    """bag_info (every bad bag raises), and with `task` the demonstrations' task and dims checked."""
    info = bags.bag_info(bag)
    if task:
        bags.read_demonstrations(bag, task=task)
    return info


def cmd_info(a, prog: str) -> int:
    try:
        info = _check(a.bag, a.task)
    except bags.BagError as e:
        return _err(prog, str(e))
    try:
        print(json.dumps(info, indent=1, default=str) if a.json else bags.format_info(info), flush=True)
    except BrokenPipeError:  # `dac-bag info BAG | head`
        sys.stdout = open(os.devnull, "w")
    return 0


# ---- play ------------------------------------------------------------------------------------------------


def _parse_remaps(remaps: list[str]) -> dict[str, str]:
    out = {}
    for r in remaps:
        src, sep, dst = r.partition(":=")
        if not sep or not src.startswith("/") or not dst.startswith("/"):
            raise ValueError(f"--remap {r!r}: expected /from:=/to")
        out[src] = dst
    return out


def cmd_play(a, prog: str) -> int:
    if a.rate < 0:
        return _err(prog, f"--rate {a.rate}: must be >= 0 (0 = as fast as possible)")
    try:
        remaps = _parse_remaps(a.remap)
    except ValueError as e:
        return _err(prog, str(e))
    try:  # check the whole bag (structure, CRCs, metadata, demonstrations) before publishing anything
        info = _check(a.bag, a.task)
    except bags.BagError as e:
        return _err(prog, str(e))
    topics = {t["name"]: t["type"] for t in info["topics"] if t["count"] > 0}
    counts = {t["name"]: t["count"] for t in info["topics"]}
    if a.topics:
        unknown = sorted(set(a.topics) - set(topics))
        if unknown:
            return _err(prog, f"{a.bag}: topics {unknown} are not in the bag (it has {sorted(topics)})")
        topics = {k: v for k, v in topics.items() if k in a.topics}
    start_ns = info["start_ns"] + int(a.start_offset * 1e9)

    stop = _Stop()
    rclpy = _init_ros(stop)
    from dac_msgs.msg import Status
    from rclpy.duration import Duration

    from dac_ros.ros import topics as dac_topics
    from dac_ros.ros.bag_io import message_class, player_qos

    node = rclpy.create_node(a.node_name)
    log = node.get_logger()
    try:
        publishers = {}
        for topic, type_name in topics.items():
            try:
                cls = message_class(type_name)
            except ValueError as e:
                return _err(prog, f"{a.bag}: {topic}: {e}")
            publishers[topic] = node.create_publisher(cls, remaps.get(topic, topic), player_qos(counts[topic]))
        status_pub = node.create_publisher(Status, dac_topics.STATUS, dac_topics.STATUS_QOS)
        log.info(
            f"playing {info['message_count']} messages from {a.bag} on "
            f"{sorted(remaps.get(t, t) for t in publishers)} (domain {node.context.get_domain_id()})"
        )
        if a.wait_for_subscribers > 0:
            log.info(f"waiting for {a.wait_for_subscribers} subscriber(s) on {sorted(publishers)}")
            deadline = time.monotonic() + a.wait_timeout if a.wait_timeout > 0 else float("inf")
            while not stop and min(p.get_subscription_count() for p in publishers.values()) < a.wait_for_subscribers:
                if time.monotonic() > deadline:
                    return _err(
                        prog,
                        f"no {a.wait_for_subscribers} subscriber(s) on {sorted(publishers)} within {a.wait_timeout} s",
                    )
                rclpy.spin_once(node, timeout_sec=0.05)
        # a bag recorded before the header (bags/*/ as shipped) is published in today's layout: rclpy would
        # drop the old CDR silently (it fails to deserialize), so its transitions go out with NO_HEADER
        legacy = info.get("demonstrations", {}).get("header") is False
        reencoded: dict[int, bytes] | None = {} if legacy else None  # by message index: once, for every pass
        passes = 0
        while not stop:
            published, demos, last_seq = _play_once(a, topics, publishers, start_ns, stop, reencoded)
            if stop:
                break
            for p in publishers.values():  # reliable: wait until the matched subscribers have everything
                p.wait_for_all_acked(Duration(seconds=a.ack_timeout))
            status_pub.publish(
                Status(
                    node=a.node_name,
                    state=dac_topics.DEMOS_DONE_STATE,
                    received=published,
                    accepted=demos,
                    demo_size=demos,
                    last_seq=last_seq,
                )
            )
            passes += 1
            log.info(
                f"published {published} messages ({demos} demonstration transitions) from {a.bag}; "
                f"end marker on {dac_topics.STATUS}"
            )
            if not a.loop:
                break
        status_pub.wait_for_all_acked(Duration(seconds=a.ack_timeout))
        deadline = time.monotonic() + a.linger
        while not stop and time.monotonic() < deadline:  # late transient_local subscribers are served now
            rclpy.spin_once(node, timeout_sec=min(0.1, max(0.0, deadline - time.monotonic())))
        if stop and passes == 0:
            log.warning(f"stopped by {stop.signal} before the bag was played completely")
        return 0
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


def _play_once(
    a, topics: dict[str, str], publishers: dict, start_ns: int, stop: _Stop, reencoded: dict[int, bytes] | None = None
) -> tuple[int, int, int]:
    """One pass over the bag: publish every selected message (raw CDR) on its (remapped) topic, paced by
    the log times divided by --rate (0: no pacing); `reencoded` (not None: the bag's Transitions have no header):
    each is re-encoded in the current layout (the header empty), on the first pass, and kept there by its index
    for the passes of --loop. Returns (published, transitions, last transition seq)."""
    published = demos = last_seq = 0
    t0_wall = None
    for i, m in enumerate(bags.read_messages(a.bag, topics=set(topics), raw=True)):
        if stop:
            break
        if m.log_time_ns < start_ns:
            continue
        if a.rate > 0:
            if t0_wall is None:
                t0_wall, t0_bag = time.monotonic(), m.log_time_ns
            wait = t0_wall + (m.log_time_ns - t0_bag) / 1e9 / a.rate - time.monotonic()
            if wait > 0:
                stop.event.wait(wait)
        data = m.message
        if reencoded is not None and m.type == bags.TRANSITION_TYPE:
            if i not in reencoded:
                reencoded[i] = bags.encode_transition(bags.decode_transition(data, header=False))
            data = reencoded[i]
        publishers[m.topic].publish(data)
        published += 1
        if m.type == bags.TRANSITION_TYPE:
            demos += 1
            last_seq = bags.transition_seq(m.message)
    return published, demos, last_seq


# ---- record ----------------------------------------------------------------------------------------------


def cmd_record(a, prog: str) -> int:
    if not a.topics and not a.all:
        return _err(prog, "name the topics to record, or --all")
    custom = {}
    for kv in a.custom_data:
        k, sep, v = kv.partition("=")
        if not sep or not k:
            return _err(prog, f"--custom-data {kv!r}: expected KEY=VALUE")
        custom[k] = v
    out = Path(a.output or time.strftime("rosbag2_%Y_%m_%d-%H_%M_%S"))
    try:
        writer = bags.BagWriter(out)
    except FileExistsError as e:
        return _err(prog, str(e))
    writer.custom_data = {"recorder": "dac-bag record", **custom}

    stop = _Stop()
    rclpy = _init_ros(stop)
    from dac_ros.ros.bag_io import message_class, qos_to_rosbag2, recorder_qos

    node = rclpy.create_node(a.node_name)
    log = node.get_logger()
    subscriptions = {}
    skipped: set[str] = set()
    state = {"n": 0}
    limit = a.max_messages if a.max_messages > 0 else None

    def callback_for(topic: str):
        def on_message(data: bytes, info) -> None:
            if limit is not None and state["n"] >= limit:
                return
            received = info.get("received_timestamp", 0) if isinstance(info, dict) else 0
            source = info.get("source_timestamp", 0) if isinstance(info, dict) else 0
            log_time = received or time.time_ns()
            writer.write(topic, data, log_time, source or log_time)
            state["n"] += 1
            if limit is not None and state["n"] >= limit:
                stop.event.set()

        return on_message

    def discover() -> None:
        own = {node.get_fully_qualified_name()}
        for topic, types in node.get_topic_names_and_types():
            if topic in subscriptions or topic in skipped or (not a.all and topic not in a.topics):
                continue
            if a.all and topic in ("/rosout", "/parameter_events"):
                continue
            pubs = [
                p
                for p in node.get_publishers_info_by_topic(topic)
                if f"{p.node_namespace.rstrip('/')}/{p.node_name}" not in own
            ]
            if not pubs:
                continue
            type_name = types[0]
            try:
                cls = message_class(type_name)
                writer.add_topic(topic, type_name, [qos_to_rosbag2(p.qos_profile) for p in pubs])
            except (ValueError, bags.BagError) as e:
                log.error(f"not recording {topic}: {e}")
                skipped.add(topic)
                continue
            qos = recorder_qos([p.qos_profile for p in pubs])
            subscriptions[topic] = node.create_subscription(cls, topic, callback_for(topic), qos, raw=True)
            log.info(f"recording {topic} ({type_name}, {qos.reliability.name.lower()}, {qos.durability.name.lower()})")

    t_start = time.monotonic()
    next_discovery = 0.0
    try:
        while not stop:
            now = time.monotonic()
            if a.duration > 0 and now - t_start >= a.duration:
                break
            if now >= next_discovery:
                discover()
                next_discovery = now + 0.1
            rclpy.spin_once(node, timeout_sec=0.02)
    finally:
        for sub in subscriptions.values():
            node.destroy_subscription(sub)
        writer.close()
        node.destroy_node()
        rclpy.try_shutdown()
    missing = sorted(set(a.topics) - set(subscriptions))
    why = f" (stopped by {stop.signal})" if stop.signal else ""
    print(
        f"{prog}: recorded {writer.message_count} messages on {len(subscriptions)} topic(s) to {out}{why}"
        + (f"; never saw a publisher on {missing}" if missing else ""),
        file=sys.stderr,
    )
    return 0


# ---- import ----------------------------------------------------------------------------------------------


def cmd_import(a, prog: str) -> int:
    """A bag of the robot's own topics -> a demonstration bag (dac_ros.robot.importer); a bad robot YAML is a bad
    argument (exit 2), a bag that cannot give demonstrations exit 1."""
    from dac_ros.robot import load_config
    from dac_ros.robot.importer import RobotBagError, import_robot_bag

    try:
        cfg = load_config(a.robot)
    except ValueError as e:
        print(f"{prog}: error: {e}", file=sys.stderr)
        return 2
    try:
        transitions, report = import_robot_bag(a.bag, cfg, a.reward_delay)
        for line in report.lines():
            print(f"import: {line}", flush=True)
        if not transitions:
            return _err(prog, f"{a.bag}: no step could be aligned (see the dropped counts above)")
        out = bags.write_demonstration_bag(
            a.output,
            transitions,
            {
                "task": cfg.task,
                "recorder": "dac-bag import",
                "source_bag": str(a.bag),
                "robot_config": str(a.robot),
                "rate_hz": cfg.rate_hz,
                "reward_delay": cfg.reward.delay or a.reward_delay,
                "dropped": dict(report.dropped),
            },
            step_period_ns=int(round(cfg.period * 1e9)),
        )
    except (bags.BagError, RobotBagError, FileExistsError) as e:
        return _err(prog, str(e))
    print(f"import: wrote {out} ({len(transitions)} transitions of {cfg.task})", flush=True)
    return 0


# ---- entry point -----------------------------------------------------------------------------------------


def build_parser(prog: str = "dac-bag") -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=prog, description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="command", required=True)

    info = sub.add_parser("info", help="print a bag's topics, counts, duration and demonstrations")
    info.add_argument("bag", help="bag directory (or .mcap file)")
    info.add_argument("--json", action="store_true", help="print the summary as JSON")
    info.add_argument("--task", help="fail unless the demonstrations are for this task (name and dims)")

    play = sub.add_parser("play", help="publish a bag's messages")
    play.add_argument("bag")
    play.add_argument("--rate", type=float, default=1.0, help="speed factor on the log times; 0: as fast as possible")
    play.add_argument("--loop", action="store_true", help="play again after the end (end marker after each pass)")
    play.add_argument("--remap", action="append", default=[], metavar="/FROM:=/TO", help="rename a topic")
    play.add_argument("--start-offset", type=float, default=0.0, metavar="S", help="skip the first S seconds")
    play.add_argument("--topics", nargs="+", default=[], help="play only these topics")
    play.add_argument("--task", help="refuse to play unless the demonstrations are for this task (name and dims)")
    play.add_argument(
        "--wait-for-subscribers",
        type=int,
        default=0,
        metavar="N",
        help="before publishing, wait until every played topic has N subscribers",
    )
    play.add_argument(
        "--wait-timeout",
        type=float,
        default=0.0,
        metavar="S",
        help="give up waiting for subscribers after S seconds (0: wait forever)",
    )
    play.add_argument(
        "--linger",
        type=float,
        default=0.0,
        metavar="S",
        help="stay alive S seconds after the end marker so late transient_local subscribers get all",
    )
    play.add_argument(
        "--ack-timeout",
        type=float,
        default=10.0,
        metavar="S",
        help="wait up to S seconds for matched reliable subscribers to acknowledge each pass",
    )
    play.add_argument("--node-name", default=PLAYER_NODE)

    rec = sub.add_parser("record", help="record live topics into a new bag")
    rec.add_argument("topics", nargs="*", help="topics to record")
    rec.add_argument("-a", "--all", action="store_true", help="record every topic (but /rosout, /parameter_events)")
    rec.add_argument("-o", "--output", default="", help="bag directory to create (default rosbag2_<date>-<time>)")
    rec.add_argument("--max-messages", type=int, default=0, metavar="N", help="stop after N messages (0: no limit)")
    rec.add_argument("--duration", type=float, default=0.0, metavar="S", help="stop after S seconds (0: no limit)")
    rec.add_argument(
        "--custom-data",
        nargs="*",
        default=[],
        metavar="KEY=VALUE",
        help="custom_data entries for metadata.yaml (e.g. task=Hopper-v5)",
    )
    rec.add_argument("--node-name", default="bag_recorder")

    imp = sub.add_parser("import", help="turn a bag of a robot's standard topics into demonstrations")
    imp.add_argument("bag", help="bag of the robot's topics (ros2 bag record of JointState, commands, reward, ...)")
    imp.add_argument("--robot", required=True, help="the robot YAML of the bridge (docs/robot.md)")
    imp.add_argument("-o", "--output", required=True, help="demonstration bag directory to create")
    imp.add_argument(
        "--reward-delay",
        type=int,
        default=10,
        metavar="N",
        help="the delayed-reward window when the YAML's reward.delay is not set (the run's reward_delay)",
    )
    return p


def main(argv: list[str] | None = None, prog: str = "dac-bag") -> int:
    """Entry point of `dac-bag` and of `ros2 bag` (which passes the arguments after `bag`)."""
    a = build_parser(prog).parse_args(argv)
    return {"info": cmd_info, "play": cmd_play, "record": cmd_record, "import": cmd_import}[a.command](a, prog)


if __name__ == "__main__":
    sys.exit(main())
