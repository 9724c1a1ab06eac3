"""Declare a node's publishers and subscriptions from the contract's topic handles.

``publisher(node, topics.PLANT_POSE)`` and ``subscription(node, topics.FORCE, callback)``
take the type and the QoS from the contract, so a node names each topic once, by its
handle, and keeps the returned rclpy entity. Chain topics are raw by default (CDR bytes in
and out, ``contract.codec`` gives them meaning).
"""
from __future__ import annotations

import importlib
from collections.abc import Callable
from functools import cache

from rclpy.node import Node
from rclpy.publisher import Publisher
from rclpy.qos import QoSProfile
from rclpy.subscription import Subscription

from trajstab_ros.bag.errors import MessageDefinitionError
from trajstab_ros.bag.msgdef import split_type_name
from trajstab_ros.contract import qos
from trajstab_ros.contract.topics import CHAIN, CLOCK, SETPOINT, Topic


@cache
def message_class(type_name: str) -> type:
    """The rclpy message class of ``pkg/msg/Type`` (or ``pkg/Type``); ImportError if it is
    not installed."""
    try:
        package, namespace, name = split_type_name(type_name)
        return getattr(importlib.import_module(f"{package}.{namespace}"), name)
    except (ImportError, AttributeError, MessageDefinitionError) as error:
        raise ImportError(f"type {type_name} is not installed") from error


def publisher(node: Node, topic: Topic, profile: QoSProfile | None = None) -> Publisher:
    """``node``'s publisher of ``topic`` with the contract's publisher QoS (or ``profile``)."""
    return node.create_publisher(message_class(topic.type), topic.name,
                                 profile or qos.PUBLISHER[topic.role])


def subscription(node: Node, topic: Topic, callback: Callable, *, raw: bool | None = None,
                 profile: QoSProfile | None = None) -> Subscription:
    """``node``'s subscription to ``topic`` with the contract's subscription QoS (or
    ``profile``); raw (bytes to ``callback``) by default for chain topics, setpoints and
    /clock."""
    raw = topic.role in (CHAIN, SETPOINT, CLOCK) if raw is None else raw
    return node.create_subscription(message_class(topic.type), topic.name, callback,
                                    profile or qos.SUBSCRIPTION[topic.role], raw=raw)


def count_publishers(node: Node, topic: Topic) -> int:
    """Publishers of ``topic`` in ``node``'s namespace."""
    return node.count_publishers(node.resolve_topic_name(topic.name))


def count_subscribers(node: Node, topic: Topic) -> int:
    """Subscriptions to ``topic`` in ``node``'s namespace."""
    return node.count_subscribers(node.resolve_topic_name(topic.name))
