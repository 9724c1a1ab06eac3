"""A peer that creates and destroys publishers without pause, until SIGTERM.

Every other participant of its domain then handles writer removals continuously in its
discovery thread: the condition under which destroying a Fast DDS participant can deadlock
(test_exit.py). On SIGTERM it finishes the cycle (its publishers destroyed) and ends with
``os._exit``: no endpoint of it is left to expire in its peers' graphs later.
Usage: ``python churn_writers.py`` (domain from ROS_DOMAIN_ID).
"""
from __future__ import annotations

import os
import signal

import rclpy
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions
from std_msgs.msg import String

BATCH = 10  # publishers created, then destroyed, per cycle


def main() -> None:
    stop = []
    signal.signal(signal.SIGTERM, lambda *_: stop.append(True))
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)  # SIGTERM is the loop's
    node = Node("_churn_writers")
    print("churning", flush=True)
    cycle = 0
    while not stop:
        publishers = [node.create_publisher(String, f"churn_{cycle % 7}_{i}", 10)
                      for i in range(BATCH)]
        for publisher in publishers:
            node.destroy_publisher(publisher)
        cycle += 1
    os._exit(0)  # its publishers are gone; the participant goes with the process


if __name__ == "__main__":
    main()
