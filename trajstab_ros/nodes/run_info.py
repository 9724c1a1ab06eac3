"""The resolved parameters of the loop's nodes, for the run record (``contract.run_record``).

- ``node_parameters(node)``: every parameter a node in this process holds, as JSON values.
- ``ParameterCollector``: the same from nodes in other processes, through their parameter
  services (``rcl_interfaces`` ListParameters, then GetParameters), for a recorder that
  runs beside a graph it did not build (``ros2 launch ... record:=true``).

Why the parameter services, asked once per node as soon as the node's services are up:
the values are the nodes' own (params files, ``-p``, defaults and rclpy's built-ins, after
every validation), which no file the recorder could read gives; the requests are
asynchronous (the recorder's executor is never blocked) and each node answers two small
requests once, from its executor, before or while it steps: nothing a lockstep step waits
for. Asking at the end instead would fail: ``ros2 launch`` signals every node at once when
the plant exits, and the plant is gone by then. A parameter changed while the run goes on
(``ros2 param set``) arrives on ``/parameter_events``, which every node publishes anyway;
the collector keeps those changes (stamped with the recorder's clock) beside the values it
fetched, so a record says that the run did not use one parameter set throughout.
"""
from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

from rcl_interfaces.msg import ParameterEvent
from rclpy.node import Node
from rclpy.parameter import parameter_value_to_python
from rclpy.parameter_client import AsyncParameterClient

from trajstab_ros.contract.run_record import json_value


def node_parameters(node: Node) -> dict[str, Any]:
    """Every parameter of ``node`` (this process), name -> JSON value."""
    return {name: json_value(parameter.value)
            for name, parameter in sorted(node.get_parameters_by_prefix("").items())}


@dataclass
class _Remote:
    """One node being asked: its client, the names it listed, its values once in."""

    client: AsyncParameterClient
    requested: bool = False
    values: dict[str, Any] | None = None
    error: str | None = None


@dataclass
class ParameterChange:
    """A parameter set on a node after its values were fetched (``time_ns``: the
    recorder's clock when the event arrived)."""

    node: str
    name: str
    value: Any
    time_ns: int


@dataclass
class ParameterCollector:
    """Fetches the parameters of the nodes ``names`` (relative to ``owner``'s namespace)
    from their parameter services. Call ``poll()`` now and then (the recorder's graph
    timer); it never waits."""

    owner: Node
    names: Iterable[str]
    _remotes: dict[str, _Remote] = field(default_factory=dict)
    changes: list[ParameterChange] = field(default_factory=list)

    def __post_init__(self) -> None:
        namespace = self.owner.get_namespace().rstrip("/")
        self._full = {name: f"{namespace}/{name}" for name in self.names}
        self._events = None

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
        """Start the requests of nodes that appeared and offer their services."""
        present = None
        for name, full in self._full.items():
            remote = self._remotes.get(name)
            if remote is not None and remote.requested:
                continue
            if present is None:
                present = {f"{ns.rstrip('/')}/{n}"
                           for n, ns in self.owner.get_node_names_and_namespaces()}
            if full not in present:
                continue
            if remote is None:
                remote = self._remotes[name] = _Remote(AsyncParameterClient(self.owner, full))
            if not remote.client.services_are_ready():
                continue
            remote.requested = True
            future = remote.client.list_parameters([], 0)
            future.add_done_callback(lambda f, r=remote: self._on_list(r, f))
            if self._events is None:  # changes from now on (every node publishes them)
                self._events = remote.client.on_parameter_event(self._on_event)

    def _on_list(self, remote: _Remote, future) -> None:
        result = future.result()
        if result is None:
            remote.error = "ListParameters failed"
            return
        names = sorted(result.result.names)
        request = remote.client.get_parameters(names)
        request.add_done_callback(lambda f: self._on_get(remote, names, f))

    def _on_get(self, remote: _Remote, names: list[str], future) -> None:
        result = future.result()
        if result is None or len(result.values) != len(names):
            remote.error = "GetParameters failed"
            return
        remote.values = {name: json_value(parameter_value_to_python(value))
                         for name, value in zip(names, result.values, strict=True)}

    def _on_event(self, event: ParameterEvent) -> None:
        node = next((name for name, full in self._full.items() if full == event.node), None)
        if node is None or self._remotes.get(node) is None \
                or self._remotes[node].values is None:
            return  # not ours, or not fetched yet (the fetch has the value)
        now = self.owner.get_clock().now().nanoseconds
        for parameter in (*event.new_parameters, *event.changed_parameters):
            value = json_value(parameter_value_to_python(parameter.value))
            if self._remotes[node].values.get(parameter.name) != value:
                self.changes.append(ParameterChange(node, parameter.name, value, now))

    def destroy(self) -> None:
        if self._events is not None:
            self.owner.destroy_subscription(self._events)
            self._events = None
