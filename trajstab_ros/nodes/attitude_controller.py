"""The attitude controller node: torque (body frame) of the seed's Q2 or Q3 law.

Pairs ``plant/pose`` and ``plant/twist`` by identical stamp and publishes ``control/torque``
(WrenchStamped, frame ``body``) with that stamp, exactly once per stamp. The law
(parameter ``law``: q2 | q3) is ``core.controllers.attitude_command``. The target attitude
is the parameter ``target_rotvec`` or the latest ``attitude/setpoint`` (QuaternionStamped,
body→world), whichever was set last. attitude/setpoint is read twice: volatile (any reliable
publisher, ROS's default QoS included) and transient-local (a latched publisher's latest
target reaches a controller started after it); a setpoint stamped older than the one in
force is ignored, so a latched copy that arrives after a newer live one does not undo it.

On ``/diagnostics`` (once per episode, cleared when it ends): ``invalid_state`` ERROR for a
pose/twist pair that is not finite or has a non-unit quaternion (rejected, nothing published
for its stamp: in lockstep the plant holds the last torque after its ``command_timeout``),
``invalid_setpoint`` ERROR for such an attitude/setpoint (ignored, the target stays), and
``singular`` WARN where the law has no well-defined restoring torque (Q2 at π from the
target, Q3 where its desired rate vanishes or the log map jumps): the core returns a
bounded torque there, which is published.
"""
from __future__ import annotations

import numpy as np
from rclpy.node import Node

from trajstab_ros.contract import codec, ports, qos, topics
from trajstab_ros.contract.codec import InvalidMessage, Stamped
from trajstab_ros.contract.topics import Topic
from trajstab_ros.core import attitude, schema
from trajstab_ros.core.config import AttitudeConfig
from trajstab_ros.core.controllers import attitude_command
from trajstab_ros.core.plant import seconds
from trajstab_ros.nodes.diagnostics import ERROR, WARN, DiagnosticsReporter
from trajstab_ros.nodes.lockstep import ChainInputs, ChainWatch, Outbox, OutputGate
from trajstab_ros.nodes.parameters import NodeParameters, describe
from trajstab_ros.nodes.runner import run_node

POSE, TWIST, SETPOINT = topics.PLANT_POSE, topics.PLANT_TWIST, topics.ATTITUDE_SETPOINT


class AttitudeControllerNode(Node):
    """Torque towards the target attitude (see module docstring)."""

    def __init__(self, node_name: str = "attitude_controller", **kwargs) -> None:
        super().__init__(node_name, **kwargs)
        self._node_parameters = NodeParameters(self, schema.ATTITUDE_CONTROLLER,
                                          on_change=self._on_config)
        self._config: AttitudeConfig = self._node_parameters.config
        self._target_rotation: np.ndarray | None = None  # None: the parameter's target
        self._target_stamp: int | None = None  # stamp of the newest attitude/setpoint applied
        self.answered = 0
        self.last_angle_error = float("nan")
        self._torque_pub = ports.publisher(self, topics.TORQUE)
        self.diagnostics = DiagnosticsReporter(self, self._config.diagnostics_period)
        self.outbox = Outbox(self, self.diagnostics)
        self._output_gate = OutputGate(
            self, [self._torque_pub],
            self._node_parameters.values["wait_for_subscribers"], self._answer,
            answer_every_held=self._node_parameters.values["answer_every_held_state"])
        # Raw: the chain is CDR bytes in and out (contract.codec gives them meaning).
        self._inputs = ChainInputs(self, (POSE, TWIST), self._output_gate.submit, self.diagnostics,
                                   "invalid_state",
                                   on_repeat=self.outbox.resend_answer)
        # Names what it waits for once that lasts (a timer that only looks: nothing in
        # the per-message path).
        self.watch = ChainWatch(self, self._inputs, self._output_gate, self.diagnostics)
        for profile in (None, qos.SETPOINT_LATCHED_SUBSCRIPTION):  # live and latched targets
            ports.subscription(self, SETPOINT, self._on_setpoint, profile=profile)

    def _on_config(self, config: AttitudeConfig) -> None:
        if not np.array_equal(config.target_rotvec, self._config.target_rotvec):
            self._target_rotation = None  # the parameter was set last: it is the target
        self._config = config
        self.diagnostics.throttle = config.diagnostics_period

    def _on_setpoint(self, data: bytes) -> None:
        stamp_ns = None
        try:
            msg = codec.decode(SETPOINT, data)
            stamp_ns = msg.stamp_ns
            quaternion = codec.checked_quaternion(msg.values, f"{SETPOINT.name}.quaternion")
        except InvalidMessage as problem:
            self.diagnostics.report("invalid_setpoint", ERROR,
                                    f"ignored {SETPOINT.name}: {problem}; target unchanged",
                                    stamp_ns=stamp_ns)
            return
        self.diagnostics.clear("invalid_setpoint", f"{SETPOINT.name} valid again")
        if self._target_stamp is not None and stamp_ns < self._target_stamp:
            return  # older than the target in force (e.g. a latched copy arriving late)
        self._target_stamp = stamp_ns
        self._target_rotation = attitude.quat_to_matrix(quaternion)


    def _answer(self, inputs: dict[Topic, Stamped]) -> None:
        pose, twist = inputs[POSE], inputs[TWIST]
        t_ns = pose.stamp_ns
        try:
            measurement = codec.measurement_from_stamped(pose, twist)
        except InvalidMessage as problem:
            self.diagnostics.report(
                "invalid_state", ERROR,
                f"rejected {POSE.name} + {TWIST.name}: {problem}; no torque for that stamp",
                {"t": seconds(t_ns), "stamp_ns": t_ns}, stamp_ns=t_ns)
            return
        self.diagnostics.clear("invalid_state", "states valid again", stamp_ns=t_ns)
        command = attitude_command(self._config, measurement, self._target_rotation)
        try:
            msg = codec.torque_to_cdr(command.torque, t_ns, "body")
        except InvalidMessage as problem:  # the core guarantees a finite torque; a guard
            self.diagnostics.report("invalid_torque", ERROR, f"not published: {problem}",
                                    {"t": seconds(t_ns)}, stamp_ns=t_ns)
            return
        if command.singular:
            self.diagnostics.report(
                "singular", WARN,
                f"attitude at or near a singular point of the {self._config.law} law: "
                "bounded torque",
                {"t": seconds(t_ns), "angle_error_rad": command.angle_error}, stamp_ns=t_ns)
        else:
            self.diagnostics.clear("singular", "away from singular attitudes", stamp_ns=t_ns)
        self.outbox.answer(t_ns, (self._torque_pub, msg))
        self.answered += 1
        self.last_angle_error = command.angle_error


def main(args: list[str] | None = None) -> int:
    """``attitude_controller`` executable."""
    return run_node("attitude_controller",
                    "Attitude controller (seed Q2 or Q3 law) of trajstab_ros.",
                    AttitudeControllerNode, args,
                    parameters_help=describe(schema.ATTITUDE_CONTROLLER))


if __name__ == "__main__":
    from trajstab_ros.nodes.teardown import exit_now

    exit_now(main())
