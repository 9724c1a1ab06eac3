"""A run as bag topics: write a reference-loop ``Run`` into a bag, read any bag back.

``write_run_bag`` turns ``core.reference.run_discrete``'s arrays into the messages the ROS
graph publishes (same types, stamps, QoS and log times = simulated stamps), so a reference
run and a ROS run are read by the same tools. ``read_run_bag`` reads any rosbag2 bag with our
topics (``plant/pose``, ``plant/twist``, ``trajectory/error``, optionally
``trajectory/segment``, ``trajectory/markers``, ``attitude/setpoint``) into an
``analysis.Series`` plus the reference curves and, when the bag was written by ``trajstab
run``, the run's parameters (rosbag2 ``custom_data`` key ``trajstab.run``, JSON).

No rclpy.init is needed: messages are (de)serialised with ``rclpy.serialization``.
"""
from __future__ import annotations

import dataclasses
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from rclpy.serialization import deserialize_message, serialize_message
from std_msgs.msg import String
from visualization_msgs.msg import Marker, MarkerArray

from trajstab_ros.app.analysis import ReferenceCurve, Series, linearized_distance
from trajstab_ros.bag import BagReader, BagWriter
from trajstab_ros.contract import codec, qos, run_record, topics
from trajstab_ros.contract.topics import Topic
from trajstab_ros.core import schema
from trajstab_ros.core.config import LoopConfig, segment_path_spec
from trajstab_ros.core.paths import PlanarPath
from trajstab_ros.core.plant import seconds
from trajstab_ros.core.reference import Run
from trajstab_ros.nodes.markers import path_markers, path_message

#: rosbag2 custom_data key of the run record (``contract.run_record``: scenario, engine,
#: every node's resolved parameters, source revision).
RUN_INFO_KEY = run_record.RUN_INFO_KEY
POSE, TWIST, ERROR = topics.PLANT_POSE, topics.PLANT_TWIST, topics.PATH_ERROR
SEGMENT, MARKERS, ATTITUDE_SETPOINT = topics.SEGMENT, topics.MARKERS, topics.ATTITUDE_SETPOINT
REQUIRED_TOPICS = (POSE, TWIST, ERROR)


class RunBagError(ValueError):
    """A bag that cannot be read as a run (the message says what is missing)."""


# ---------------------------------------------------------------- writing

def write_run_bag(path: Path, run: Run, loop: LoopConfig, custom_data: Mapping[str, str],
                  target_quaternion: np.ndarray | None = None,
                  metadata_records: Mapping[str, Mapping[str, str]] | None = None) -> int:
    """Write ``run`` as the graph's topics into the new bag directory ``path``.

    Per sample k with stamp t_k (log time t_k), in the order the graph publishes them:
    plant/pose, plant/twist, /clock, trajectory/{velocity,accel}_setpoint, trajectory/error,
    trajectory/segment and trajectory/path (when the active segment changes), control/force,
    control/torque (when the loop has an attitude controller); trajectory/markers and
    attitude/setpoint once at t_0. The values are those the nodes would publish (angular
    velocity in world, error x = φ1, y = φ2, z = ṡ_des − ṡ). ``metadata_records``: MCAP
    Metadata records ({name: string map}) written at the end. Returns the number of messages
    written.
    """
    for name in ("position", "quaternion", "velocity", "angular_velocity", "phi1", "phi2",
                 "speed_error", "velocity_setpoint", "accel_setpoint", "force", "torque"):
        if not np.all(np.isfinite(getattr(run, name))):  # no NaN reaches a message
            raise RunBagError(f"run.{name} is not finite: nothing written")
    frame = loop.plant.frame_id
    segments = loop.trajectory.segments
    n = len(run)
    stamps = np.arange(n, dtype=np.int64) * loop.plant.dt_ns
    zeros = np.zeros((n, 3))
    per_step: list[tuple[Topic, list[bytes]]] = [
        (POSE, codec.encode_many(POSE, stamps, np.hstack([run.position, run.quaternion]),
                                 frame)),
        (TWIST, codec.encode_many(
            TWIST, stamps, np.hstack([run.velocity, run.angular_velocity]), frame)),
        (topics.CLOCK_TOPIC, codec.encode_clock_many(stamps)),
        (topics.VELOCITY_SETPOINT, codec.encode_many(
            topics.VELOCITY_SETPOINT, stamps, np.hstack([run.velocity_setpoint, zeros]), frame)),
        (topics.ACCEL_SETPOINT, codec.encode_many(
            topics.ACCEL_SETPOINT, stamps, np.hstack([run.accel_setpoint, zeros]), frame)),
        (ERROR, codec.encode_many(
            ERROR, stamps, np.stack([run.phi1, run.phi2, run.speed_error], axis=1), frame)),
    ]
    commands = [(topics.FORCE, codec.encode_many(
        topics.FORCE, stamps, np.hstack([run.force, zeros]), frame))]
    if loop.attitude is not None:
        commands.append((topics.TORQUE, codec.encode_many(
            topics.TORQUE, stamps, np.hstack([zeros, run.torque]), "body")))
    segment = np.asarray(run.segment)
    switches = {int(k): segment[k]  # the first sample and each change of segment
                for k in np.flatnonzero(np.r_[True, segment[1:] != segment[:-1]])[:n]}
    written = [topic for topic, _ in per_step] + [SEGMENT, topics.PATH, MARKERS] + \
        [topic for topic, _ in commands]
    if loop.attitude is not None:
        written.append(ATTITUDE_SETPOINT)
    names = {topic: topic.resolved() for topic in written}
    switches_messages: dict[int, list[tuple[str, bytes]]] = {}
    for k, index in switches.items():
        t_ns = int(stamps[k])
        segment = segments[int(index)]
        switches_messages[k] = [
            (names[SEGMENT], serialize_message(String(data=segment.name))),
            (names[topics.PATH], serialize_message(path_message(segment.path, frame, t_ns)))]
    with BagWriter(path, custom_data=custom_data) as writer:
        for name, record in (metadata_records or {}).items():
            writer.set_metadata_record(name, record)
        for topic in written:
            writer.add_topic(names[topic], topic.type, [qos.offered(topic)])
        writer.write(names[MARKERS], serialize_message(
            path_markers([(s.name, s.path) for s in segments], frame)), 0)
        if loop.attitude is not None:
            writer.write(names[ATTITUDE_SETPOINT],
                         codec.attitude_setpoint_to_cdr(target_quaternion, 0, frame), 0)
        writer.write_many(_step_messages(stamps, [(names[t], d) for t, d in per_step],
                                         [(names[t], d) for t, d in commands],
                                         switches_messages))
        return writer.message_count


def _step_messages(stamps: np.ndarray, per_step: list[tuple[str, list[bytes]]],
                   commands: list[tuple[str, list[bytes]]],
                   switches: Mapping[int, list[tuple[str, bytes]]]
                   ) -> Iterator[tuple[str, bytes, int]]:
    """(topic, CDR, log time) of every step k in the graph's order: the state's topics, the
    segment switch's (at k in ``switches``), the commands."""
    for k, t_ns in enumerate(stamps.tolist()):
        for name, datas in per_step:
            yield name, datas[k], t_ns
        if k in switches:
            for name, data in switches[k]:
                yield name, data, t_ns
        for name, datas in commands:
            yield name, datas[k], t_ns


# ---------------------------------------------------------------- reading

@dataclass(frozen=True)
class RunBag:
    """What a bag says about a run.

    ``series`` one row per stamp present on pose, twist and error; ``curves`` from the
    latest trajectory/markers (may be empty); ``info`` the ``trajstab run`` record
    (scenario, engine, parameters) or None; ``namespace`` the topics' prefix ('' = root);
    ``message_counts`` per topic."""

    path: Path
    series: Series
    curves: tuple[ReferenceCurve, ...]
    info: dict[str, Any] | None
    namespace: str
    message_counts: dict[str, int]

    @property
    def parameters(self) -> dict[str, dict[str, Any]] | None:
        """{node: {flat parameter: value}} of the run, if the bag records them."""
        return None if self.info is None else self.info.get("parameters")


def _find_namespace(topics: Mapping[str, Any]) -> str:
    """The prefix under which the bag has plant/pose: '' for /plant/pose, '/robot1' for
    /robot1/plant/pose. Raises RunBagError if there is none or several."""
    pose = POSE.name
    if "/" + pose in topics:
        return ""
    candidates = sorted(name[: -len(pose) - 1] for name in topics
                        if name.endswith("/" + pose))
    if len(candidates) == 1:
        return candidates[0]
    if not candidates:
        listed = ", ".join(sorted(topics)) or "none"
        raise RunBagError(f"no {pose} topic in the bag (topics: {listed}); is it a trajstab "
                          "run?")
    raise RunBagError(f"several namespaces with {pose}: {', '.join(candidates)}")


#: The stamped topics a run bag is read from (chain layouts, decoded by contract.codec).
_STAMPED = (POSE, TWIST, ERROR, ATTITUDE_SETPOINT)


def _stamped_arrays(topic: Topic, datas: list[bytes]) -> tuple[np.ndarray, np.ndarray]:
    """(stamps ns, values) of one of our stamped topics, sorted by stamp, one row per
    distinct stamp (the first kept)."""
    stamps, values = codec.decode_many(topic, datas)
    stamps, first = np.unique(stamps, return_index=True)
    return stamps, values[first]


def read_run_bag(path: str | Path) -> RunBag:
    """Read a bag (directory or .mcap) into a RunBag.

    Raises the bag package's BagError subclasses for a missing/damaged file and RunBagError
    for a bag without our topics or without samples."""
    path = Path(path)
    reader = BagReader(path)
    namespace = _find_namespace(reader.topics)

    def name(topic: Topic) -> str:
        return topic.resolved(namespace or "/")

    missing = [topic for topic in REQUIRED_TOPICS if name(topic) not in reader.topics]
    if missing:
        raise RunBagError(f"the bag has no {', '.join(name(t) for t in missing)}; a run needs "
                          f"{', '.join(t.name for t in REQUIRED_TOPICS)}")
    # One pass over the bag, raw bytes per topic (log time kept for the latched topics).
    wanted = {name(topic): topic for topic in (*_STAMPED, SEGMENT, MARKERS)}
    raw: dict[Topic, list[bytes]] = {topic: [] for topic in wanted.values()}
    log_times: dict[Topic, list[int]] = {SEGMENT: [], MARKERS: []}
    for message in reader.messages([n for n in wanted if n in reader.topics]):
        topic = wanted[message.topic]
        raw[topic].append(message.data)
        if topic in log_times:
            log_times[topic].append(message.log_time)

    pose_t, pose_v = _stamped_arrays(POSE, raw[POSE])
    twist_t, twist_v = _stamped_arrays(TWIST, raw[TWIST])
    error_t, error_v = _stamped_arrays(ERROR, raw[ERROR])
    stamps = np.intersect1d(np.intersect1d(pose_t, twist_t), error_t)
    if len(stamps) == 0:
        raise RunBagError(f"{path}: no stamp has all of pose, twist and error: nothing to "
                          "analyse")
    pose_v = pose_v[np.searchsorted(pose_t, stamps)]
    twist_v = twist_v[np.searchsorted(twist_t, stamps)]
    error_v = error_v[np.searchsorted(error_t, stamps)]

    # Active segment: the last trajectory/segment message logged at or before the stamp.
    segment_names = [deserialize_message(data, String).data for data in raw[SEGMENT]]
    names = list(dict.fromkeys(segment_names))
    if segment_names:
        logged = np.array(log_times[SEGMENT], dtype=np.int64)
        codes = np.array([names.index(n) for n in segment_names])
        order = np.argsort(logged, kind="stable")
        which = np.maximum(np.searchsorted(logged[order], stamps, side="right") - 1, 0)
        segment = codes[order][which]
    else:
        names = ["path"]
        segment = np.zeros(len(stamps), dtype=int)

    # Attitude target: the last attitude/setpoint stamped at or before the sample (the
    # first one before that).
    target = None
    if raw[ATTITUDE_SETPOINT]:
        sp_t, sp_v = _stamped_arrays(ATTITUDE_SETPOINT, raw[ATTITUDE_SETPOINT])
        target = sp_v[np.maximum(np.searchsorted(sp_t, stamps, side="right") - 1, 0)]

    curves: tuple[ReferenceCurve, ...] = ()
    if raw[MARKERS]:
        latest = deserialize_message(raw[MARKERS][int(np.argmax(log_times[MARKERS]))],
                                     MarkerArray)
        curves = tuple(
            ReferenceCurve(marker.text or f"path {marker.id}",
                              np.array([[p.x, p.y, p.z] for p in marker.points]))
            for marker in latest.markers
            if marker.action == Marker.ADD and marker.type == Marker.LINE_STRIP
            and marker.points)

    info = None
    custom = reader.metadata.custom_data if reader.metadata is not None else {}
    try:
        info = run_record.from_custom_data(custom)
        if info is None and reader.metadata is None:  # a bare .mcap file keeps it here
            info = run_record.from_mcap_metadata(reader.metadata_records())
    except run_record.RunRecordError:
        info = None

    t = np.array([seconds(int(s)) for s in stamps])
    series = Series(t=t, position=pose_v[:, :3], velocity=twist_v[:, :3], error=error_v,
                    segment=segment, segment_names=tuple(names), quaternion=pose_v[:, 3:7],
                    target_quaternion=target, angular_velocity=twist_v[:, 3:6])
    bag = RunBag(path=path, series=series, curves=curves, info=info, namespace=namespace,
                 message_counts={n: s.message_count for n, s in reader.topics.items()})
    distance = path_distances(bag)
    if distance is not None:
        bag = RunBag(path, _with_distance(series, distance), curves, info, namespace,
                     bag.message_counts)
    return bag


def _with_distance(series: Series, distance: np.ndarray) -> Series:
    return dataclasses.replace(series, distance=distance)


# ---------------------------------------------------------------- geometry from parameters

def trajectory_values(parameters: Mapping[str, Mapping[str, Any]] | None
                      ) -> dict[str, Any] | None:
    """The trajectory manager's validated parameters (defaults filled), or None."""
    if not parameters or schema.TRAJECTORY_MANAGER not in parameters:
        return None
    try:
        return schema.validate_node(schema.TRAJECTORY_MANAGER,
                                    parameters[schema.TRAJECTORY_MANAGER])
    except schema.ParameterError:
        return None


def segment_paths(parameters: Mapping[str, Mapping[str, Any]] | None) -> dict[str, Any]:
    """{segment name: core path} of the run's trajectory manager ({} if unknown)."""
    from trajstab_ros.core.config import ConfigError, trajectory_config_from_parameters

    if not parameters or schema.TRAJECTORY_MANAGER not in parameters:
        return {}
    try:
        config = trajectory_config_from_parameters(parameters[schema.TRAJECTORY_MANAGER])
    except ConfigError:
        return {}
    return {segment.name: segment.path for segment in config.segments}


def surface_specs(parameters: Mapping[str, Mapping[str, Any]] | None
                  ) -> list[tuple[str, dict[str, Any]]]:
    """(segment, surface spec) of every space-curve segment's two surfaces, in order."""
    values = trajectory_values(parameters)
    if values is None or schema.law_dim(values["law"]) != 3:
        return []
    specs = []
    for segment in values["segments"]:
        spec = segment_path_spec(values, segment, 3)
        specs += [(segment, spec["surface1"]), (segment, spec["surface2"])]
    return specs


def path_distances(bag: RunBag) -> np.ndarray | None:
    """Distance (m) of every sample to its segment's path linearised there
    (``analysis.linearized_distance``), when the bag's parameters define the paths of all
    its segments; else None."""
    paths = segment_paths(bag.parameters)
    series = bag.series
    if not paths or any(name not in paths for name in series.segment_names):
        return None
    distance = np.empty(len(series.t))
    with np.errstate(all="ignore"):  # a diverged run has huge values: inf, not a warning
        for index, segment_name in enumerate(series.segment_names):
            rows = np.flatnonzero(series.segment == index)
            if len(rows):
                distance[rows] = _segment_distance(paths[segment_name], series.position[rows])
    return distance


def _segment_distance(path, positions: np.ndarray) -> np.ndarray:
    """Linearised distance (m) of ``positions`` (n, 3) to one path."""
    if isinstance(path, PlanarPath):
        phi = np.array([[path.phi.value(q[:2])] for q in positions])
        grads = np.array([[path.phi.gradient(q[:2])] for q in positions])
    else:
        phi = np.array([[path.phi1.value(q), path.phi2.value(q)] for q in positions])
        grads = np.array([[path.phi1.gradient(q), path.phi2.gradient(q)] for q in positions])
    return linearized_distance(phi, grads)
