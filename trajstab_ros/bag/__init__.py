"""rosbag2-compatible MCAP bags: write, read and schedule playback (ROS-free).

``BagWriter`` writes a bag directory (``metadata.yaml`` + ``<name>_0.mcap``) as rosbag2's
Jazzy MCAP storage plugin does; ``BagReader`` reads such bags (and bare .mcap files,
recovering what a killed recording flushed); ``PlaybackSchedule`` is the timing of
``player``. The ROS side (subscriptions, publishers) lives in ``trajstab_ros.nodes``.
"""
from trajstab_ros.bag.errors import (
    BagCorruptError,
    BagEmptyError,
    BagError,
    BagNotFoundError,
    BagTruncatedError,
    BagWriteError,
    MessageDefinitionError,
    NotABagError,
)
from trajstab_ros.bag.metadata import BagMetadata, TopicMetadata
from trajstab_ros.bag.msgdef import message_definition, type_description_hash
from trajstab_ros.bag.qos import OfferedQos
from trajstab_ros.bag.reader import BagMessage, BagReader, TopicSummary
from trajstab_ros.bag.writer import DEFAULT_CHUNK_SIZE, BagWriter

__all__ = [
    "DEFAULT_CHUNK_SIZE",
    "BagCorruptError",
    "BagEmptyError",
    "BagError",
    "BagMessage",
    "BagMetadata",
    "BagNotFoundError",
    "BagReader",
    "BagTruncatedError",
    "BagWriteError",
    "BagWriter",
    "MessageDefinitionError",
    "NotABagError",
    "OfferedQos",
    "TopicMetadata",
    "TopicSummary",
    "message_definition",
    "type_description_hash",
]
