"""Whether an rclpy executor serves a slow periodic timer on time while a fast busy timer and a message stream keep
it busy: the free-running learner's situation (docs/ros.md, "Faults and restarts": its 1 ms `train_slice` timer
of 20 ms slices, its 0.5 s `tick` that repeats nacks, and the sims' transitions arriving).

One process, two nodes: a publisher thread sends std_msgs/Float64MultiArray (30 floats) at --rate Hz; the other
node has a subscription whose callback takes --handler-ms (a sleep: the message's handling), a 1 ms timer whose
callback takes 20 ms, and a 0.5 s timer that records the time since its last call. Prints, per executor, the
messages handled, the busy timer's calls, and the largest and mean gap between the 0.5 s timer's calls.

Usage: .venv/bin/python benchmarks/diagnostics/diagnose_executor_tick.py [--seconds 8] [--rate 100]
       [--handler-ms 0.5] [--executors events,single] [--repeats 1]
"""

from __future__ import annotations

import argparse
import os
import statistics
import threading
import time


def run(executor: str, seconds: float, rate: float, handler_s: float) -> dict:
    import rclpy
    from rclpy.node import Node
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from std_msgs.msg import Float64MultiArray

    rclpy.init()
    try:
        sub_node, pub_node = Node("tick_probe"), Node("tick_probe_pub")
        qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        counts, gaps = {"messages": 0, "busy": 0}, []
        last = [time.monotonic()]

        def on_message(_msg) -> None:
            counts["messages"] += 1
            time.sleep(handler_s)

        def busy() -> None:
            counts["busy"] += 1
            time.sleep(0.02)

        def tick() -> None:
            now = time.monotonic()
            gaps.append(now - last[0])
            last[0] = now

        sub_node.create_subscription(Float64MultiArray, "/tick_probe", on_message, qos)
        sub_node.create_timer(0.001, busy)
        sub_node.create_timer(0.5, tick)
        pub = pub_node.create_publisher(Float64MultiArray, "/tick_probe", qos)
        end = time.monotonic() + seconds
        sent = [0]

        def publish() -> None:
            msg = Float64MultiArray(data=[0.0] * 30)
            while time.monotonic() < end:
                pub.publish(msg)
                sent[0] += 1
                time.sleep(1.0 / rate)

        if executor == "events":
            from rclpy.experimental import EventsExecutor

            ex = EventsExecutor()
        else:
            from rclpy.executors import SingleThreadedExecutor

            ex = SingleThreadedExecutor()
        ex.add_node(sub_node)
        last[0] = time.monotonic()
        threading.Thread(target=publish, daemon=True).start()
        while time.monotonic() < end:
            ex.spin_once(timeout_sec=0.1)
        ex.shutdown()
        return {
            "executor": executor,
            "sent": sent[0],
            "handled": counts["messages"],
            "busy_calls": counts["busy"],
            "ticks": len(gaps),
            "max_gap_s": round(max(gaps), 3) if gaps else None,
            "mean_gap_s": round(statistics.fmean(gaps), 3) if gaps else None,
        }
    finally:
        rclpy.shutdown()


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seconds", type=float, default=8.0)
    p.add_argument("--rate", type=float, default=100.0, help="messages per second")
    p.add_argument("--handler-ms", type=float, default=0.5, help="milliseconds each message's callback takes")
    p.add_argument("--executors", default="events,single")
    p.add_argument("--repeats", type=int, default=1, help="runs of each executor, interleaved")
    a = p.parse_args()
    print(
        f"rate {a.rate:g} Hz, {a.handler_ms:g} ms per message, a 1 ms timer of 20 ms calls, a 0.5 s timer; "
        f"{a.seconds:g} s; load {[round(x, 2) for x in os.getloadavg()]}"
    )
    for name in [n for _ in range(a.repeats) for n in a.executors.split(",")]:
        r = run(name, a.seconds, a.rate, a.handler_ms / 1e3)
        print(
            f"{name:7s} sent {r['sent']:5d} handled {r['handled']:5d} busy calls {r['busy_calls']:4d} | 0.5 s timer: "
            f"{r['ticks']} calls, largest gap {r['max_gap_s']} s, mean {r['mean_gap_s']} s"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
