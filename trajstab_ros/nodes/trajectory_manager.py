"""The trajectory manager node: segment schedule + guidance law, one setpoint per state.

For every (plant/pose, plant/twist) pair with the same stamp it runs
``core.controllers.TrajectoryLogic.setpoint`` and publishes, with that stamp:
``trajectory/velocity_setpoint`` (TwistStamped, v_d, world), ``trajectory/accel_setpoint``
(AccelStamped, feed-forward acceleration, world) and ``trajectory/error`` (Vector3Stamped:
x = φ1, y = φ2, z = ṡ_des − ṡ). Latched: ``trajectory/segment`` (std_msgs/String, on change)
``trajectory/markers`` (MarkerArray: each segment's path as a LINE_STRIP, re-published
when the geometry changes) and ``trajectory/path`` (nav_msgs/Path of the active segment,
stamped with the state that entered it, published with each switch and when the active
path's geometry changes).

On ``/diagnostics`` (once per episode, cleared when it ends):
- ``invalid_state`` ERROR: a pose/twist pair that is not finite or has a non-unit
  quaternion (``core.validation``) is rejected and nothing is published for its stamp. In
  lockstep that is safe: the plant gets no command for that stamp, steps after its
  ``command_timeout`` with the last valid commands held (and reports that), and the next
  state is answered normally; a NaN never reaches a law or a topic.
- ``singular`` WARN: the state is at or near a singular point of the active path (a
  circle's centre, a cylinder's axis, parallel surface normals): the core's law returns a
  bounded setpoint there, which is published.
"""
from __future__ import annotations

from rclpy.node import Node
from std_msgs.msg import String

from trajstab_ros.contract import codec, ports, topics
from trajstab_ros.contract.codec import InvalidMessage, Stamped
from trajstab_ros.contract.topics import Topic
from trajstab_ros.core import schema
from trajstab_ros.core.config import TrajectoryConfig
from trajstab_ros.core.controllers import TrajectoryLogic
from trajstab_ros.core.plant import seconds
from trajstab_ros.nodes.diagnostics import ERROR, WARN, DiagnosticsReporter
from trajstab_ros.nodes.lockstep import ChainInputs, ChainWatch, Outbox, OutputGate
from trajstab_ros.nodes.markers import TracedPaths
from trajstab_ros.nodes.parameters import NodeParameters, describe
from trajstab_ros.nodes.runner import run_node

POSE, TWIST = topics.PLANT_POSE, topics.PLANT_TWIST


class TrajectoryManagerNode(Node):
    """Schedule + law; answers every plant state exactly once (see module docstring)."""

    def __init__(self, node_name: str = "trajectory_manager", **kwargs) -> None:
        super().__init__(node_name, **kwargs)
        self._node_parameters = NodeParameters(self, schema.TRAJECTORY_MANAGER,
                                          on_change=self._on_config)
        self._logic = TrajectoryLogic(self._node_parameters.config)
        self._active_name: str | None = None
        self.answered = 0

        self._velocity_pub = ports.publisher(self, topics.VELOCITY_SETPOINT)
        self._accel_pub = ports.publisher(self, topics.ACCEL_SETPOINT)
        self._error_pub = ports.publisher(self, topics.PATH_ERROR)
        self._segment_pub = ports.publisher(self, topics.SEGMENT)
        self._markers_pub = ports.publisher(self, topics.MARKERS)
        self._path_pub = ports.publisher(self, topics.PATH)
        self._path_stamp_ns = 0  # stamp of the state that entered the active segment
        self.diagnostics = DiagnosticsReporter(self, self._logic.config.diagnostics_period)
        self.outbox = Outbox(self, self.diagnostics)
        self._output_gate = OutputGate(
            self, [self._velocity_pub, self._accel_pub],
            self._node_parameters.values["wait_for_subscribers"], self._answer,
            answer_every_held=self._node_parameters.values["answer_every_held_state"],
            observed=[self._error_pub])
        # Raw: the chain is CDR bytes in and out (contract.codec gives them meaning).
        self._inputs = ChainInputs(self, (POSE, TWIST), self._output_gate.submit, self.diagnostics,
                                   "invalid_state",
                                   on_repeat=self.outbox.resend_answer)
        # Names what it waits for once that lasts (a timer that only looks: nothing in
        # the per-message path).
        self.watch = ChainWatch(self, self._inputs, self._output_gate, self.diagnostics)
        self._frame_id = "world"
        self._traced = self._trace()
        self._publish_markers()
        config = self._logic.config
        self.get_logger().info(
            f"law {config.law}, segments {[segment.name for segment in config.segments]}")

    @property
    def active_segment(self) -> str:
        return self._logic.active_segment.name

    # ------------------------------------------------------------------ parameters

    def _on_config(self, config: TrajectoryConfig) -> None:
        """New gains/geometry/segment list from the next state on (schedule state kept)."""
        old_paths = [(s.name, s.path) for s in self._logic.config.segments]
        self._logic.reconfigure(config)
        self.diagnostics.throttle = config.diagnostics_period
        if [(s.name, s.path) for s in config.segments] != old_paths:
            self._traced = self._trace()
            self._publish_markers()
            if self._active_name is not None:
                self._publish_path(self._path_stamp_ns)

    # ------------------------------------------------------------------ states


    def _answer(self, inputs: dict[Topic, Stamped]) -> None:
        pose, twist = inputs[POSE], inputs[TWIST]
        t_ns = pose.stamp_ns
        self._frame_id = pose.frame_id or self._frame_id
        try:
            measurement = codec.measurement_from_stamped(pose, twist)
        except InvalidMessage as problem:
            self.diagnostics.report(
                "invalid_state", ERROR,
                f"rejected {POSE.name} + {TWIST.name}: {problem}; no setpoint for that stamp",
                {"t": seconds(t_ns), "stamp_ns": t_ns}, stamp_ns=t_ns)
            return
        self.diagnostics.clear("invalid_state", "states valid again", stamp_ns=t_ns)
        index, setpoint = self._logic.setpoint(seconds(t_ns), measurement)
        name = self._logic.config.segments[index].name
        try:
            velocity, accel, error = codec.setpoint_to_cdr(setpoint, t_ns, self._frame_id)
        except InvalidMessage as problem:  # the core guarantees finite setpoints; a guard
            self.diagnostics.report("invalid_setpoint", ERROR,
                                    f"not published: {problem}", {"segment": name},
                                    stamp_ns=t_ns)
            return
        if setpoint.singular:
            self.diagnostics.report(
                "singular", WARN,
                f"state at or near a singular point of segment '{name}': bounded setpoint",
                {"segment": name, "t": seconds(t_ns),
                 "position": [float(v) for v in measurement.position]}, stamp_ns=t_ns)
        else:
            self.diagnostics.clear("singular", "away from singular points", stamp_ns=t_ns)
        self.outbox.answer(t_ns, (self._velocity_pub, velocity), (self._accel_pub, accel),
                           (self._error_pub, error))
        self.answered += 1
        if name != self._active_name:
            self._active_name = name
            self._segment_pub.publish(String(data=name))
            self._path_stamp_ns = t_ns
            self._publish_path(t_ns)
            self.get_logger().info(f"segment '{name}' from t = {seconds(t_ns):g} s")

    def _trace(self) -> TracedPaths:
        """Every segment's path traced, its nav_msgs/Path built: here, not at a switch (the
        first one is inside the first answer, i.e. inside the lockstep run)."""
        return TracedPaths([(s.name, s.path) for s in self._logic.config.segments])

    def _publish_markers(self) -> None:
        self._markers_pub.publish(self._traced.markers(self._frame_id))

    def _publish_path(self, stamp_ns: int) -> None:
        """The active segment's path (frame of the latest state), latched."""
        if any(segment.name == self._active_name for segment in self._logic.config.segments):
            self._path_pub.publish(self._traced.path(self._active_name, self._frame_id,
                                                     stamp_ns))


def main(args: list[str] | None = None) -> int:
    """``trajectory_manager`` executable."""
    return run_node("trajectory_manager",
                    "Segment schedule and guidance law (Q1 field, Q2 task space, Q3 "
                    "passivity) of trajstab_ros.", TrajectoryManagerNode, args,
                    parameters_help=describe(schema.TRAJECTORY_MANAGER))


if __name__ == "__main__":
    from trajstab_ros.nodes.teardown import exit_now

    exit_now(main())
