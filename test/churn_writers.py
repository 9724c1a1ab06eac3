"""A peer that creates and destroys publishers without pause, until killed.

Every other participant of its domain then handles writer removals continuously in its
discovery thread: the condition under which destroying a Fast DDS participant can deadlock
(test_exit.py). Usage: ``python churn_writers.py`` (domain from ROS_DOMAIN_ID).
"""
from __future__ import annotations

import rclpy
from rclpy.node import Node
from std_msgs.msg import String

BATCH = 10  # publishers created, then destroyed, per cycle


def main() -> None:
    rclpy.init()
    node = Node("_churn_writers")
    print("churning", flush=True)
    cycle = 0
    while True:
        publishers = [node.create_publisher(String, f"churn_{cycle % 7}_{i}", 10)
                      for i in range(BATCH)]
        for publisher in publishers:
            node.destroy_publisher(publisher)
        cycle += 1


if __name__ == "__main__":
    main()
