"""The translational controller node: F = m (a_ff − k_q (q̇ − v_d)), world frame.

Pairs ``plant/twist``, ``trajectory/velocity_setpoint`` and ``trajectory/accel_setpoint`` by
identical stamp and publishes ``control/force`` (WrenchStamped, frame ``world``) with that
stamp, exactly once per stamp. The law is ``core.controllers.translational_command``.

An input that is not finite (``core.validation``) is rejected with an ``invalid_input``
ERROR on ``/diagnostics`` and nothing is published for its stamp (in lockstep the plant
then holds the last force after its ``command_timeout``); no NaN is ever published.
"""
from __future__ import annotations

from rclpy.node import Node

from trajstab_ros.contract import codec, ports, topics
from trajstab_ros.contract.codec import InvalidMessage, Stamped
from trajstab_ros.contract.topics import Topic
from trajstab_ros.core import schema
from trajstab_ros.core.config import TranslationalConfig
from trajstab_ros.core.controllers import translational_command
from trajstab_ros.core.plant import Measurement, seconds
from trajstab_ros.nodes.diagnostics import ERROR, DiagnosticsReporter
from trajstab_ros.nodes.lockstep import ChainInputs, ChainWatch, Outbox, OutputGate
from trajstab_ros.nodes.parameters import NodeParameters, describe
from trajstab_ros.nodes.runner import run_node

TWIST, VELOCITY, ACCEL = topics.PLANT_TWIST, topics.VELOCITY_SETPOINT, topics.ACCEL_SETPOINT


class TranslationalControllerNode(Node):
    """Force from the setpoints and the measured twist (see module docstring)."""

    def __init__(self, node_name: str = "translational_controller", **kwargs) -> None:
        super().__init__(node_name, **kwargs)
        self._node_parameters = NodeParameters(self, schema.TRANSLATIONAL_CONTROLLER,
                                          on_change=self._on_config)
        self._config: TranslationalConfig = self._node_parameters.config
        self.answered = 0
        self._force_pub = ports.publisher(self, topics.FORCE)
        self.diagnostics = DiagnosticsReporter(self, self._config.diagnostics_period)
        self.outbox = Outbox(self, self.diagnostics)
        self._output_gate = OutputGate(
            self, [self._force_pub],
            self._node_parameters.values["wait_for_subscribers"], self._answer,
            answer_every_held=self._node_parameters.values["answer_every_held_state"])
        # Raw: the chain is CDR bytes in and out (contract.codec gives them meaning).
        self._inputs = ChainInputs(self, (TWIST, VELOCITY, ACCEL), self._output_gate.submit,
                                   self.diagnostics, "invalid_input",
                                   on_repeat=self.outbox.resend_answer)
        # Names what it waits for once that lasts (a timer that only looks: nothing in
        # the per-message path).
        self.watch = ChainWatch(self, self._inputs, self._output_gate, self.diagnostics)

    def _on_config(self, config: TranslationalConfig) -> None:
        self._config = config
        self.diagnostics.throttle = config.diagnostics_period


    def _answer(self, inputs: dict[Topic, Stamped]) -> None:
        t_ns = inputs[TWIST].stamp_ns
        try:
            velocity = codec.linear_velocity_from_stamped(inputs[TWIST])
            velocity_setpoint = codec.velocity_setpoint_from_stamped(inputs[VELOCITY])
            accel_setpoint = codec.accel_setpoint_from_stamped(inputs[ACCEL])
        except InvalidMessage as problem:
            self.diagnostics.report(
                "invalid_input", ERROR, f"rejected input: {problem}; no force for that stamp",
                {"t": seconds(t_ns), "stamp_ns": t_ns}, stamp_ns=t_ns)
            return
        self.diagnostics.clear("invalid_input", "inputs valid again", stamp_ns=t_ns)
        # Only the linear velocity enters the law; the rest of Measurement is unused.
        measurement = Measurement(None, None, velocity, None)  # (position, quaternion, v, ω)
        force = translational_command(self._config, velocity_setpoint, accel_setpoint,
                                      measurement)
        try:
            msg = codec.force_to_cdr(force, t_ns, "world")
        except InvalidMessage as problem:  # finite inputs, overflow in the law: a guard
            self.diagnostics.report("invalid_force", ERROR, f"not published: {problem}",
                                    {"t": seconds(t_ns)}, stamp_ns=t_ns)
            return
        self.outbox.answer(t_ns, (self._force_pub, msg))
        self.answered += 1


def main(args: list[str] | None = None) -> int:
    """``translational_controller`` executable."""
    return run_node("translational_controller",
                    "Translational controller F = m(a_ff - k_q(v - v_d)) of trajstab_ros.",
                    TranslationalControllerNode, args,
                    parameters_help=describe(schema.TRANSLATIONAL_CONTROLLER))


if __name__ == "__main__":
    from trajstab_ros.nodes.teardown import exit_now

    exit_now(main())
