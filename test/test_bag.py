"""trajstab_ros.bag: rosbag2-compatible MCAP bags, proven with independent readers.

The bags written here are read back with ``mcap_ros2`` (decodes with the schemas we wrote:
proves the definitions) and ``rosbags`` (opens the directory through metadata.yaml, decodes
with its own Jazzy type store: proves metadata and CDR). A writer killed with SIGKILL or
stopped by a full disk leaves the data up to its last flush readable.
"""
from __future__ import annotations

import array
import dataclasses
import os
import random
import signal
import subprocess
import sys
import textwrap
from dataclasses import dataclass
from pathlib import Path

import pytest
import yaml
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped, TwistStamped, WrenchStamped
from mcap.reader import make_reader
from mcap.records import Channel, Schema
from rclpy.serialization import deserialize_message, serialize_message
from rosgraph_msgs.msg import Clock
from std_msgs.msg import String
from visualization_msgs.msg import Marker, MarkerArray

from trajstab_ros.bag import (
    BagCorruptError,
    BagEmptyError,
    BagError,
    BagNotFoundError,
    BagReader,
    BagTruncatedError,
    BagWriteError,
    BagWriter,
    NotABagError,
    OfferedQos,
    message_definition,
)
from trajstab_ros.bag.metadata import BagMetadata, FileInformation, MetadataText
from trajstab_ros.bag.qos import qos_list_to_yaml

LATCHED = OfferedQos(depth=1, durability="transient_local")
DT_NS = 10_000_000  # 10 ms steps of the fake run


def stamp(t_ns: int) -> Time:
    return Time(sec=t_ns // 1_000_000_000, nanosec=t_ns % 1_000_000_000)


def pose(k: int) -> PoseStamped:
    msg = PoseStamped()
    msg.header.stamp = stamp(k * DT_NS)
    msg.header.frame_id = "world"
    msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = 0.5 * k, -1.0 * k, 2.0
    msg.pose.orientation.z, msg.pose.orientation.w = 0.6, 0.8
    return msg


def twist(k: int) -> TwistStamped:
    msg = TwistStamped()
    msg.header.stamp = stamp(k * DT_NS)
    msg.header.frame_id = "world"
    msg.twist.linear.x, msg.twist.angular.z = 0.25 * k, -0.125 * k
    return msg


def force(k: int) -> WrenchStamped:
    msg = WrenchStamped()
    msg.header.stamp = stamp(k * DT_NS)
    msg.header.frame_id = "world"
    msg.wrench.force.x, msg.wrench.force.y = 3.0 + k, -7.5
    return msg


def markers() -> MarkerArray:
    marker = Marker(ns="phi1", id=1, type=Marker.LINE_STRIP, action=Marker.ADD)
    marker.header.frame_id = "world"
    marker.scale.x = 0.05
    marker.color.g, marker.color.a = 1.0, 1.0
    return MarkerArray(markers=[marker])


def diagnostics(k: int) -> DiagnosticArray:
    status = DiagnosticStatus(level=DiagnosticStatus.WARN, name="plant: command_timeout",
                              message="holding last command", hardware_id="/plant",
                              values=[KeyValue(key="step", value=str(k))])
    msg = DiagnosticArray(status=[status])
    msg.header.stamp = stamp(k * DT_NS)
    return msg


#: A run of the topic contract: (topic, type, QoS, message factory by step or None = once).
STEPS = 50
CONTRACT_RUN = [
    ("/clock", "rosgraph_msgs/msg/Clock", OfferedQos(depth=10),
     lambda k: Clock(clock=stamp(k * DT_NS))),
    ("/plant/pose", "geometry_msgs/msg/PoseStamped", LATCHED, pose),
    ("/plant/twist", "geometry_msgs/msg/TwistStamped", LATCHED, twist),
    ("/control/force", "geometry_msgs/msg/WrenchStamped", LATCHED, force),
    ("/trajectory/segment", "std_msgs/msg/String", LATCHED, None),
    ("/trajectory/markers", "visualization_msgs/msg/MarkerArray", LATCHED, None),
    ("/diagnostics", "diagnostic_msgs/msg/DiagnosticArray", OfferedQos(depth=10), None),
]
ONCE = {"/trajectory/segment": String(data="phi1"), "/trajectory/markers": markers(),
        "/diagnostics": diagnostics(7)}


def write_contract_bag(path: Path, **writer_options) -> dict[str, list]:
    """Write STEPS lockstep steps of the contract; returns the messages per topic."""
    written: dict[str, list] = {topic: [] for topic, *_ in CONTRACT_RUN}
    with BagWriter(path, **writer_options) as writer:
        for topic, type_name, qos, _ in CONTRACT_RUN:
            writer.add_topic(topic, type_name, [qos])
        for topic, msg in ONCE.items():
            writer.write(topic, serialize_message(msg), 0)
            written[topic].append(msg)
        for k in range(STEPS):
            for topic, _, _, make in CONTRACT_RUN:
                if make is not None:
                    msg = make(k)
                    writer.write(topic, serialize_message(msg), k * DT_NS)
                    written[topic].append(msg)
    return written


@dataclass
class Decoded:
    """One message decoded by mcap_ros2 with the schema stored in the file."""

    schema: Schema
    channel: Channel
    log_time_ns: int
    ros_msg: object


def read_ros2(path: Path, topics: list[str] | None = None) -> list[Decoded]:
    from mcap_ros2.decoder import DecoderFactory

    with path.open("rb") as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        return [Decoded(schema, channel, message.log_time, decoded)
                for schema, channel, message, decoded in reader.iter_decoded_messages(topics)]


def rosbags_value_matches(ours, theirs) -> bool:
    """Compare a rclpy message with a rosbags-decoded one, field by field (recursively)."""
    if hasattr(ours, "get_fields_and_field_types"):
        return all(rosbags_value_matches(getattr(ours, name), getattr(theirs, name))
                   for name in ours.get_fields_and_field_types())
    if isinstance(ours, array.array):
        ours = ours.tolist()
    if isinstance(ours, bytes) and len(ours) == 1 and isinstance(theirs, int):
        ours = ours[0]  # a ROS `byte` field: bytes in rclpy, int in rosbags
    if isinstance(ours, list | tuple):
        return len(ours) == len(theirs) and all(
            rosbags_value_matches(a, b) for a, b in zip(ours, theirs, strict=True))
    if hasattr(theirs, "tolist"):
        theirs = theirs.tolist()
    return ours == theirs


# ---------------------------------------------------------------------- format
def test_definition_text_is_rosbag2_concatenation():
    """Root .msg verbatim, then each dependency once, sorted, depth first (rosbag2's order)."""
    definition = message_definition("geometry_msgs/msg/PoseStamped")
    assert definition.encoding == "ros2msg"
    sections = definition.text.split("\n" + "=" * 80 + "\n")
    names = [section.splitlines()[0] for section in sections[1:]]
    assert names == ["MSG: geometry_msgs/Pose", "MSG: geometry_msgs/Point",
                     "MSG: geometry_msgs/Quaternion", "MSG: std_msgs/Header",
                     "MSG: builtin_interfaces/Time"]
    assert "std_msgs/Header header" in sections[0]
    assert "uint32 nanosec" in sections[-1]
    nested = message_definition("visualization_msgs/msg/MarkerArray").text
    assert nested.count("MSG: std_msgs/Header\n") == 1  # shared dependency written once


def test_round_trip_with_mcap_ros2_and_rosbags(tmp_path):
    """Same topics, types, counts and values through both independent readers."""
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    bag = tmp_path / "run"
    written = write_contract_bag(bag)
    expected_counts = {topic: len(msgs) for topic, msgs in written.items()}

    decoded: dict[str, list] = {topic: [] for topic in written}
    for item in read_ros2(bag / "run_0.mcap"):
        decoded[item.channel.topic].append(item)
    assert {t: len(v) for t, v in decoded.items()} == expected_counts
    for k, item in enumerate(decoded["/plant/pose"]):
        assert item.schema.name == "geometry_msgs/msg/PoseStamped"
        assert item.ros_msg.pose.position.x == 0.5 * k
        assert item.ros_msg.header.stamp.nanosec == (k * DT_NS) % 1_000_000_000
        assert item.log_time_ns == k * DT_NS
    assert decoded["/trajectory/markers"][0].ros_msg.markers[0].ns == "phi1"
    assert decoded["/diagnostics"][0].ros_msg.status[0].values[0].value == "7"

    typestore = get_typestore(Stores.ROS2_JAZZY)
    with Reader(bag) as reader:
        types = {c.topic: c.msgtype for c in reader.connections}
        assert types == {topic: type_name for topic, type_name, *_ in CONTRACT_RUN}
        assert {c.topic: c.msgcount for c in reader.connections} == expected_counts
        assert reader.message_count == sum(expected_counts.values())
        pose_qos = next(c for c in reader.connections if c.topic == "/plant/pose")
        assert pose_qos.ext.offered_qos_profiles[0].durability.name == "TRANSIENT_LOCAL"
        assert pose_qos.digest.startswith("RIHS01_")
        seen: dict[str, int] = dict.fromkeys(written, 0)
        for connection, _, raw in reader.messages():
            theirs = typestore.deserialize_cdr(raw, connection.msgtype)
            ours = written[connection.topic][seen[connection.topic]]
            assert rosbags_value_matches(ours, theirs), connection.topic
            seen[connection.topic] += 1
        assert seen == expected_counts

    ours = BagReader(bag)
    assert not ours.truncated and ours.message_count == sum(expected_counts.values())
    times = [m.log_time for m in ours.messages()]
    assert times == sorted(times)
    poses = [deserialize_message(m.data, PoseStamped) for m in ours.messages(["/plant/pose"])]
    assert poses == written["/plant/pose"]


def test_mcap_records_and_metadata_yaml_are_rosbag2_v9(tmp_path):
    bag = tmp_path / "fmt"
    write_contract_bag(bag)
    with (bag / "fmt_0.mcap").open("rb") as stream:
        reader = make_reader(stream)
        assert reader.get_header().profile == "ros2"
        summary = reader.get_summary()
        assert {s.encoding for s in summary.schemas.values()} == {"ros2msg"}
        assert len(summary.schemas) == len({t for _, t, *_ in CONTRACT_RUN})
        for channel in summary.channels.values():
            assert channel.message_encoding == "cdr"
            assert set(channel.metadata) == {"offered_qos_profiles", "topic_type_hash"}
            assert yaml.safe_load(channel.metadata["offered_qos_profiles"])[0]["reliability"] \
                == "reliable"
        assert summary.statistics.message_count == STEPS * 4 + 3
        records = [m for m in reader.iter_metadata() if m.name == "rosbag2"]
        assert len(records) == 2  # after opening and before closing, as rosbag2
        final = yaml.safe_load(records[-1].metadata["serialized_metadata"])
        assert final["message_count"] == STEPS * 4 + 3

    info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert list(info) == ["version", "storage_identifier", "duration", "starting_time",
                          "message_count", "topics_with_message_count", "compression_format",
                          "compression_mode", "relative_file_paths", "files", "custom_data",
                          "ros_distro"]
    assert (info["version"], info["storage_identifier"], info["ros_distro"]) == \
        (9, "mcap", "jazzy")
    assert info["relative_file_paths"] == ["fmt_0.mcap"]
    assert info["duration"]["nanoseconds"] == (STEPS - 1) * DT_NS
    assert info["files"][0]["message_count"] == info["message_count"] == STEPS * 4 + 3
    pose_entry = next(t for t in info["topics_with_message_count"]
                      if t["topic_metadata"]["name"] == "/plant/pose")
    assert pose_entry["message_count"] == STEPS
    assert pose_entry["topic_metadata"]["offered_qos_profiles"][0]["durability"] == \
        "transient_local"
    assert pose_entry["topic_metadata"]["offered_qos_profiles"][0]["deadline"] == \
        {"sec": 9223372036, "nsec": 854775807}


def test_channel_qos_text_is_the_pure_python_emitters():
    """The channel's offered_qos_profiles string (libyaml when PyYAML has it) is the text
    PyYAML's own emitter gives for the same profiles."""
    profiles = [OfferedQos(history="keep_all", depth=1000), LATCHED,
                OfferedQos(reliability="best_effort", deadline_ns=1_500_000_000,
                           avoid_ros_namespace_conventions=True)]
    for chosen in (profiles, profiles[:1], []):
        expected = (yaml.safe_dump([p.to_dict() for p in chosen], sort_keys=False,
                                   default_flow_style=False).rstrip("\n") if chosen else "[]")
        assert qos_list_to_yaml(chosen) == expected


def test_metadata_text_is_to_yaml_with_other_numbers(tmp_path):
    """MetadataText (metadata.yaml rewritten at every flush from one emitted shape) gives
    to_yaml's text for every count and time; other topics, or a shape whose own text holds
    its marker, go through to_yaml."""
    write_contract_bag(tmp_path / "shape", custom_data={"note": "a: 'b' # c\n\u00e9"})
    shape = BagMetadata.from_yaml((tmp_path / "shape" / "metadata.yaml").read_text())
    text = MetadataText(shape)
    rng = random.Random(14)
    for _ in range(20):
        numbers = {name: rng.choice([0, 1, rng.randrange(1 << 63)]) for name in
                   shape.message_counts}
        start, duration = rng.randrange(1 << 63), rng.choice([0, rng.randrange(1 << 40)])
        files = [FileInformation(f.path, start, duration, sum(numbers.values()))
                 for f in shape.files]
        other = dataclasses.replace(shape, message_counts=numbers, starting_time_ns=start,
                                    duration_ns=duration, files=files)
        assert text.render(other) == other.to_yaml()
    fewer = dataclasses.replace(shape, topics=shape.topics[1:])
    assert text.render(fewer) == fewer.to_yaml()
    marked = dataclasses.replace(shape, custom_data={"x": MetadataText._MARKER.format(0)})
    assert MetadataText(marked).render(marked) == marked.to_yaml()


def test_custom_data_in_metadata_yaml_and_mcap(tmp_path):
    with BagWriter(tmp_path / "custom", custom_data={"scenario": "q1"}) as writer:
        writer.add_topic("/trajectory/segment", "std_msgs/msg/String")
        writer.write("/trajectory/segment", serialize_message(String(data="phi1")), 5)
        writer.set_custom_data({"scenario": "q2", "dt": "0.001"})
    metadata = BagMetadata.from_yaml((tmp_path / "custom" / "metadata.yaml").read_text())
    assert metadata.custom_data == {"scenario": "q2", "dt": "0.001"}
    with (tmp_path / "custom" / "custom_0.mcap").open("rb") as stream:
        record = [m for m in make_reader(stream).iter_metadata() if m.name == "rosbag2"][-1]
    assert yaml.safe_load(record.metadata["serialized_metadata"])["custom_data"] == \
        {"scenario": "q2", "dt": "0.001"}


@pytest.mark.parametrize("compression", ["zstd", "lz4"])
def test_chunk_compression(tmp_path, compression):
    bag = tmp_path / compression
    written = write_contract_bag(bag, compression=compression, chunk_size=2048)
    with (bag / f"{compression}_0.mcap").open("rb") as stream:
        chunks = make_reader(stream).get_summary().chunk_indexes
    assert len(chunks) > 1 and {c.compression for c in chunks} == {compression}
    poses = [m.ros_msg for m in read_ros2(bag / f"{compression}_0.mcap", ["/plant/pose"])]
    assert [p.pose.position.x for p in poses] == \
        [m.pose.position.x for m in written["/plant/pose"]]


def test_reads_a_bag_written_by_rosbags(tmp_path):
    """A bag from another writer (rosbags, rosbag2 format 9, MCAP) reads the same."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    typestore = get_typestore(Stores.ROS2_JAZZY)
    String_ = typestore.types["std_msgs/msg/String"]
    path = tmp_path / "foreign"
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        connection = writer.add_connection("/chatter", "std_msgs/msg/String",
                                           typestore=typestore)
        for k in range(5):
            writer.write(connection, 1_000 + k * 500,
                         typestore.serialize_cdr(String_(data=f"hello {k}"), "std_msgs/msg/String"))
    reader = BagReader(path)
    assert reader.metadata is not None and reader.metadata.ros_distro == "rosbags"
    assert reader.topics["/chatter"].type == "std_msgs/msg/String"
    got = [deserialize_message(m.data, String).data for m in reader.messages()]
    assert got == [f"hello {k}" for k in range(5)]
    assert [m.log_time for m in reader.messages()] == [1_000 + k * 500 for k in range(5)]


# ---------------------------------------------------------------------- durability
_KILLED_WRITER = textwrap.dedent("""
    import sys, time
    from geometry_msgs.msg import PoseStamped
    from rclpy.serialization import serialize_message
    from trajstab_ros.bag import BagWriter
    writer = BagWriter(sys.argv[1], chunk_size=4096, flush_period=None)
    writer.add_topic("/plant/pose", "geometry_msgs/msg/PoseStamped")
    msg = PoseStamped()
    for k in range(1000):
        msg.header.stamp.nanosec = k
        writer.write("/plant/pose", serialize_message(msg), k)
    print(writer.metadata(flushed_only=True).message_count, writer.message_count, flush=True)
    time.sleep(60)
""")


def test_killed_writer_leaves_flushed_chunks_readable(tmp_path):
    bag = tmp_path / "killed"
    child = subprocess.Popen([sys.executable, "-c", _KILLED_WRITER, str(bag)],
                             stdout=subprocess.PIPE, text=True)
    try:
        flushed, written = map(int, child.stdout.readline().split())
    finally:
        child.send_signal(signal.SIGKILL)
        child.wait(timeout=10)
    assert 0 < flushed < written == 1000

    with pytest.raises(BagTruncatedError) as strict:
        BagReader(bag)
    assert "truncated" in str(strict.value) and strict.value.readable_messages == flushed

    recovered = BagReader(bag, recover=True)
    assert recovered.truncated and recovered.message_count == flushed
    stamps = [deserialize_message(m.data, PoseStamped).header.stamp.nanosec
              for m in recovered.messages()]
    assert stamps == list(range(flushed))  # contiguous: every flushed message, once
    metadata = BagMetadata.from_yaml((bag / "metadata.yaml").read_text())
    assert metadata.message_count == flushed  # metadata.yaml describes what is on disk


_FULL_DISK_WRITER = textwrap.dedent("""
    import resource, signal, sys
    from trajstab_ros.bag import BagWriteError, BagWriter
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # writes past the limit fail with EFBIG
    resource.setrlimit(resource.RLIMIT_FSIZE, (20000, 20000))
    writer = BagWriter(sys.argv[1], chunk_size=1024, flush_period=None)
    writer.add_topic("/trajectory/segment", "std_msgs/msg/String")
    try:
        for k in range(100000):
            writer.write("/trajectory/segment", k.to_bytes(4, "little") * 16, k)
    except BagWriteError as error:
        writer.close()
        print(error, file=sys.stderr)
        sys.exit(3)
""")


def test_full_disk_ends_with_one_error_and_readable_bag(tmp_path):
    bag = tmp_path / "full"
    result = subprocess.run([sys.executable, "-c", _FULL_DISK_WRITER, str(bag)],
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 3, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "full" in lines[0] and str(bag) in lines[0]
    recovered = BagReader(bag, recover=True)
    values = [int.from_bytes(m.data[:4], "little") for m in recovered.messages()]
    assert len(values) > 50 and values == list(range(len(values)))
    metadata = BagMetadata.from_yaml((bag / "metadata.yaml").read_text())
    assert 0 < metadata.message_count <= len(values)


def test_metadata_yaml_follows_each_flush(tmp_path):
    bag = tmp_path / "live"
    writer = BagWriter(bag, chunk_size=1000, flush_period=None)
    writer.add_topic("/plant/pose", "geometry_msgs/msg/PoseStamped")
    data = serialize_message(pose(0))
    flushes = 0
    for k in range(100):
        writer.write("/plant/pose", data, k)
        on_disk = BagMetadata.from_yaml((bag / "metadata.yaml").read_text()).message_count
        flushed = writer.metadata(flushed_only=True).message_count
        assert on_disk == flushed <= k + 1
        flushes += on_disk == k + 1
    assert flushes >= 5
    writer.close()
    assert BagMetadata.from_yaml((bag / "metadata.yaml").read_text()).message_count == 100


# ---------------------------------------------------------------------- errors
def test_unusable_output_is_one_clear_error(tmp_path):
    blocker = tmp_path / "a_file"
    blocker.write_text("not a directory")
    with pytest.raises(BagWriteError, match="cannot create the bag directory"):
        BagWriter(blocker / "bag")
    (tmp_path / "exists").mkdir()
    with pytest.raises(BagWriteError, match="already exists"):
        BagWriter(tmp_path / "exists")
    writer = BagWriter(tmp_path / "closed")
    writer.close()
    with pytest.raises(BagWriteError, match="closed"):
        writer.add_topic("/x", "std_msgs/msg/String")


def test_reader_errors_name_the_problem(tmp_path):
    with pytest.raises(BagNotFoundError, match="not found"):
        BagReader(tmp_path / "missing")
    garbage = tmp_path / "garbage.mcap"
    garbage.write_bytes(os.urandom(4096))
    with pytest.raises(NotABagError, match="not an MCAP file"):
        BagReader(garbage)
    empty = tmp_path / "empty.mcap"
    empty.touch()
    with pytest.raises(BagEmptyError, match="empty"):
        BagReader(empty)
    (tmp_path / "not_a_bag").mkdir()
    with pytest.raises(NotABagError, match="no metadata.yaml"):
        BagReader(tmp_path / "not_a_bag")

    bag = tmp_path / "bag"
    write_contract_bag(bag, chunk_size=1024)
    file = bag / "bag_0.mcap"
    content = file.read_bytes()
    file.write_bytes(content[: len(content) // 2])  # cut in the middle of the data
    with pytest.raises(BagTruncatedError, match="truncated"):
        BagReader(bag)
    partial = BagReader(bag, recover=True)
    assert 0 < partial.message_count < STEPS * 4 + 3

    with file.open("wb") as stream:
        stream.write(content)
    with file.open("rb") as stream:
        first_chunk = make_reader(stream).get_summary().chunk_indexes[0]
    corrupted = bytearray(content)
    corrupted[first_chunk.chunk_start_offset + 100] ^= 0xFF  # inside the chunk's records
    file.write_bytes(bytes(corrupted))
    with pytest.raises(BagCorruptError, match="corrupt"):
        list(BagReader(bag).messages())

    meta = bag / "metadata.yaml"
    meta.write_text(meta.read_text().replace("storage_identifier: mcap",
                                             "storage_identifier: sqlite3"))
    with pytest.raises(NotABagError, match="sqlite3"):
        BagReader(bag)
    meta.write_text("rosbag2_bagfile_information: [")
    with pytest.raises(NotABagError, match="metadata"):
        BagReader(bag)
    file.unlink()
    meta.write_text(BagMetadata(relative_file_paths=["bag_0.mcap"]).to_yaml())
    with pytest.raises(BagNotFoundError, match="missing"):
        BagReader(bag)
    assert issubclass(BagTruncatedError, BagCorruptError) and issubclass(NotABagError, BagError)


@pytest.mark.parametrize("compression", ["none", "zstd", "lz4"])
@pytest.mark.parametrize("times", ["monotonic", "jittered"])
def test_fast_reader_equals_mcaps_own_reader(tmp_path, compression, times):
    """BagReader's direct chunk path gives exactly what mcap's reader gives, in log-time
    order (ties in file order), on many small chunks and out-of-order times."""
    path = tmp_path / "bag"
    rng = random.Random(7)
    with BagWriter(path, compression=compression, chunk_size=2048) as writer:
        writer.add_topic("/plant/pose", "geometry_msgs/msg/PoseStamped", [LATCHED])
        writer.add_topic("/control/force", "geometry_msgs/msg/WrenchStamped", [LATCHED])
        for k in range(400):
            t = k * DT_NS + (rng.randrange(-3, 4) * DT_NS if times == "jittered" else 0)
            writer.write("/plant/pose", serialize_message(pose(k)), max(t, 0))
            writer.write("/control/force", serialize_message(force(k)), max(t, 0))
    ours = [(m.topic, m.log_time, bytes(m.data)) for m in BagReader(path).messages()]
    (mcap_file,) = path.glob("*.mcap")
    with mcap_file.open("rb") as stream:
        theirs = [(channel.topic, message.log_time, bytes(message.data))
                  for _, channel, message in make_reader(stream).iter_messages(
                      log_time_order=True)]
    assert len(ours) == 800
    assert ours == theirs
    only_force = [m for m in ours if m[0] == "/control/force"]
    assert [(m.topic, m.log_time, bytes(m.data))
            for m in BagReader(path).messages(["/control/force"])] == only_force


@pytest.mark.parametrize("compression", ["none", "zstd"])
def test_a_batch_writes_what_single_writes_write(tmp_path, compression):
    """``write_many`` (the reference engine's run bag) gives the bag that one ``write`` per
    message gives, read by mcap's own reader: the same messages, sequence numbers and log
    times in the same order, chunked by size; the batch stops at an undeclared topic with
    everything before it written."""
    messages = [(("/plant/pose", serialize_message(pose(k))) if k % 3 else
                 ("/control/force", serialize_message(force(k)))) + (k * DT_NS,)
                for k in range(600)]

    def read(path: Path):
        (mcap_file,) = path.glob("*.mcap")
        with mcap_file.open("rb") as stream:
            reader = make_reader(stream)
            chunks = len(reader.get_summary().chunk_indexes)
            return chunks, [(channel.topic, message.sequence, message.log_time,
                             message.publish_time, bytes(message.data))
                            for _, channel, message in reader.iter_messages()]

    for name, batch in (("single", False), ("batch", True)):
        with BagWriter(tmp_path / name, compression=compression, chunk_size=4096) as writer:
            writer.add_topic("/plant/pose", "geometry_msgs/msg/PoseStamped", [LATCHED])
            writer.add_topic("/control/force", "geometry_msgs/msg/WrenchStamped", [LATCHED])
            if batch:
                writer.write_many(messages)
            else:
                for topic, data, log_time in messages:
                    writer.write(topic, data, log_time)
    single_chunks, single = read(tmp_path / "single")
    batch_chunks, batch = read(tmp_path / "batch")
    assert len(single) == 600 and batch == single
    assert batch_chunks == single_chunks > 1
    assert [m[1] for m in batch if m[0] == "/plant/pose"] == list(range(400))

    with BagWriter(tmp_path / "stopped") as writer:
        writer.add_topic("/plant/pose", "geometry_msgs/msg/PoseStamped", [LATCHED])
        with pytest.raises(KeyError, match="/nowhere"):
            writer.write_many([*messages[1:3], ("/nowhere", b"", 0), messages[4]])
    assert BagReader(tmp_path / "stopped").topics["/plant/pose"].message_count == 2


def test_a_refused_message_adds_nothing(tmp_path):
    """A time outside [0, 2^64) ns or an undeclared topic is refused before anything is
    added: the bag holds the messages around it, with consecutive sequence numbers."""
    with BagWriter(tmp_path / "bag") as writer:
        writer.add_topic("/plant/pose", "geometry_msgs/msg/PoseStamped", [LATCHED])
        writer.write("/plant/pose", serialize_message(pose(0)), 0)
        for log_time, publish_time in ((-1, None), (1 << 64, None), (5, -5)):
            with pytest.raises(ValueError, match="2\\^64"):
                writer.write("/plant/pose", serialize_message(pose(1)), log_time, publish_time)
        with pytest.raises(KeyError, match="/nowhere"):
            writer.write("/nowhere", b"", 1)
        writer.write("/plant/pose", serialize_message(pose(2)), 2)
        assert writer.message_counts == {"/plant/pose": 2}
    (mcap_file,) = (tmp_path / "bag").glob("*.mcap")
    with mcap_file.open("rb") as stream:
        read = [(message.sequence, message.log_time)
                for _, _, message in make_reader(stream).iter_messages()]
    assert read == [(0, 0), (1, 2)]
