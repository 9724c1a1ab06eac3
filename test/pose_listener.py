"""A subscriber of PoseStamped in a process of its own, for the player's tests.

``python pose_listener.py TOPIC [--keep-all] [--spin]``: subscribes with ROS's default QoS
(reliable, volatile, keep_last 10; ``--keep-all``: keep_all), prints ``subscribed`` once its
subscription exists, and, once a publisher of TOPIC had appeared and gone again (the player
exited) and nothing more arrives, one line: the number of messages received and the stamps
(ns) missing or out of order, as JSON ``{"received": N, "stamps": [...]}``. ``--spin`` uses
``rclpy.spin``'s executor (SingleThreadedExecutor) instead of the EventsExecutor.
"""
from __future__ import annotations

import argparse
import json

import rclpy
from geometry_msgs.msg import PoseStamped
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message, serialize_message
from rclpy.task import Future


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("topic")
    parser.add_argument("--keep-all", action="store_true")
    parser.add_argument("--spin", action="store_true")
    args = parser.parse_args()
    rclpy.init()
    node = rclpy.create_node("pose_listener")
    stamps: list[int] = []

    def on_pose(data: bytes) -> None:
        stamp = deserialize_message(data, PoseStamped).header.stamp
        stamps.append(stamp.sec * 10**9 + stamp.nanosec)

    qos = (QoSProfile(history=HistoryPolicy.KEEP_ALL, depth=1,
                      reliability=ReliabilityPolicy.RELIABLE) if args.keep_all else 10)
    node.create_subscription(PoseStamped, args.topic, on_pose, qos, raw=True)
    if args.spin:
        from rclpy.executors import SingleThreadedExecutor
        executor = SingleThreadedExecutor()
    else:
        from rclpy.experimental import EventsExecutor
        executor = EventsExecutor()
    executor.add_node(node)
    done = Future()
    state = {"seen_publisher": False, "count": -1}

    def look() -> None:
        # The player is gone (its participant left) and nothing arrived since the last look.
        publishers = node.count_publishers(args.topic)
        state["seen_publisher"] = state["seen_publisher"] or publishers > 0
        if state["seen_publisher"] and publishers == 0 and len(stamps) == state["count"]:
            done.set_result(None)
        state["count"] = len(stamps)

    node.create_timer(0.2, look)
    # Warm up (the first deserialisation loads the type support): a subscriber that keeps
    # up from the first message on.
    deserialize_message(serialize_message(PoseStamped()), PoseStamped)
    print("subscribed", flush=True)
    while not done.done():  # (the EventsExecutor's wait without a timeout never returns)
        executor.spin_until_future_complete(done, timeout_sec=0.5)
    print(json.dumps({"received": len(stamps), "stamps": stamps}), flush=True)


if __name__ == "__main__":
    main()
