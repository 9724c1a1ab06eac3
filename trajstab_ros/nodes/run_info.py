"""The resolved parameters of the loop's nodes, for the run record (``contract.run_record``).

- ``node_parameters(node)``: every parameter a node in this process holds, as JSON values.
- ``ParameterCollector``: the same from nodes in other processes, through their parameter
  services (``rcl_interfaces`` ListParameters, then GetParameters), for a recorder that
  runs beside a graph it did not build (``ros2 launch ... record:=true``).

Why the parameter services, asked per node as soon as the node's services are up (a request
unanswered after ``RESEND_AFTER`` seconds is sent again: rmw_fastrtps drops a response
when the server has not yet discovered the client's response reader, which the client's
``service_is_ready`` cannot see, ros2/rmw_fastrtps#390 and #467):
the values are the nodes' own (params files, ``-p``, defaults and rclpy's built-ins, after
every validation), which no file the recorder could read gives; the requests are
asynchronous (the recorder's executor is never blocked) and each node answers two small
requests once, from its executor, before or while it steps: nothing a lockstep step waits
for. Asking at the end instead would fail: ``ros2 launch`` signals every node at once when
the plant exits, and the plant is gone by then. A parameter changed while the run goes on
(``ros2 param set``) arrives on ``/parameter_events``, which every node publishes anyway;
the collector keeps those changes (stamped with the recorder's clock) beside the values it
fetched, so a record says that the run did not use one parameter set throughout.

Its endpoints (a ListParameters and a GetParameters client per node, one /parameter_events
subscription) are created with it, i.e. when the recorder starts, not when the nodes
appear: new endpoints announced while the graph is being matched would only add discovery
traffic at the moment the lockstep chain waits for its matches.
"""
from __future__ import annotations

import time
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

from rcl_interfaces.msg import ParameterEvent
from rcl_interfaces.srv import GetParameters, ListParameters
from rclpy.node import Node
from rclpy.parameter import parameter_value_to_python
from rclpy.qos import qos_profile_parameter_events

from trajstab_ros.contract.run_record import json_value


def node_parameters(node: Node) -> dict[str, Any]:
    """Every parameter of ``node`` (this process), name -> JSON value."""
    return {name: json_value(parameter.value)
            for name, parameter in sorted(node.get_parameters_by_prefix("").items())}


#: The ROS 2 parameter services and topic (rclcpp/rclpy names, not our contract).
_LIST, _GET, _EVENTS = "list_parameters", "get_parameters", "/parameter_events"


#: Seconds after which an unanswered request is sent again (a lost response; see above).
RESEND_AFTER = 2.0


@dataclass
class _Remote:
    """One node being asked: its two clients, the request in flight, its values once in."""

    full_name: str
    list_client: Any
    get_client: Any
    values: dict[str, Any] | None = None
    error: str | None = None
    pending: Any = None  # the Future of the request in flight
    sent_at: float = 0.0  # (monotonic s)
    names: list[str] | None = None  # listed: the GetParameters request's names


@dataclass
class ParameterChange:
    """A parameter set on a node after its values were fetched (``time_ns``: the
    recorder's clock when the event arrived)."""

    node: str
    name: str
    value: Any
    time_ns: int


class ParameterCollector:
    """Fetches the parameters of the nodes ``names`` (relative to ``owner``'s namespace)
    from their parameter services. Call ``poll()`` now and then (the recorder's graph
    timer); it never waits."""

    def __init__(self, owner: Node, names: Iterable[str]) -> None:
        self.owner = owner
        namespace = owner.get_namespace().rstrip("/")
        self._remotes: dict[str, _Remote] = {}
        for name in names:
            full = f"{namespace}/{name}"
            self._remotes[name] = _Remote(full, owner.create_client(ListParameters,
                                                                    f"{full}/{_LIST}"),
                                          owner.create_client(GetParameters, f"{full}/{_GET}"))
        self._by_full_name = {remote.full_name: name for name, remote in self._remotes.items()}
        self.changes: list[ParameterChange] = []
        self._events = owner.create_subscription(ParameterEvent, _EVENTS, self._on_event,
                                                 qos_profile_parameter_events)

    @property
    def parameters(self) -> dict[str, dict[str, Any]]:
        """{node: {parameter: value}} of the nodes fetched so far."""
        return {name: dict(remote.values) for name, remote in self._remotes.items()
                if remote.values is not None}

    def missing(self, expected: Iterable[str]) -> list[str]:
        """Those of ``expected`` whose parameters have not arrived."""
        have = self.parameters
        return [name for name in expected if name not in have]

    def poll(self) -> None:
        """Send each node whose services are up its next request, or an unanswered one
        again after RESEND_AFTER s (no waiting)."""
        now = time.monotonic()
        for remote in self._remotes.values():
            if remote.values is not None or remote.error is not None:
                continue
            if remote.pending is not None:
                if remote.pending.done() or now - remote.sent_at < RESEND_AFTER:
                    continue
                client = remote.list_client if remote.names is None else remote.get_client
                client.remove_pending_request(remote.pending)  # its answer is not awaited
            elif not (remote.list_client.service_is_ready()
                      and remote.get_client.service_is_ready()):
                continue
            self._send(remote, now)

    def _send(self, remote: _Remote, now: float) -> None:
        """The next request of ``remote``: ListParameters, then GetParameters of the
        names it listed."""
        if remote.names is None:
            request = ListParameters.Request(depth=ListParameters.Request.DEPTH_RECURSIVE)
            future = remote.list_client.call_async(request)
        else:
            future = remote.get_client.call_async(GetParameters.Request(names=remote.names))
        remote.pending, remote.sent_at = future, now
        future.add_done_callback(lambda f, r=remote: self._on_answer(r, f))

    def _on_answer(self, remote: _Remote, future) -> None:
        if future is not remote.pending:
            return  # a request sent again since; this one is not awaited
        remote.pending = None
        response = future.result()
        if remote.names is None:
            if response is None:
                remote.error = "ListParameters failed"
                return
            remote.names = sorted(response.result.names)
            self._send(remote, time.monotonic())
            return
        if response is None or len(response.values) != len(remote.names):
            remote.error = "GetParameters failed"
            return
        remote.values = {name: json_value(parameter_value_to_python(value))
                         for name, value in zip(remote.names, response.values, strict=True)}

    def _on_event(self, event: ParameterEvent) -> None:
        node = self._by_full_name.get(event.node)
        if node is None or self._remotes[node].values is None:
            return  # not ours, or not fetched yet (the fetch has the value)
        now = self.owner.get_clock().now().nanoseconds
        for parameter in (*event.new_parameters, *event.changed_parameters):
            value = json_value(parameter_value_to_python(parameter.value))
            if self._remotes[node].values.get(parameter.name) != value:
                self.changes.append(ParameterChange(node, parameter.name, value, now))

    def destroy(self) -> None:
        """Drop the clients and the subscription (idempotent)."""
        for remote in self._remotes.values():
            for client in (remote.list_client, remote.get_client):
                if client is not None:
                    self.owner.destroy_client(client)
            remote.list_client = remote.get_client = None
        if self._events is not None:
            self.owner.destroy_subscription(self._events)
            self._events = None
