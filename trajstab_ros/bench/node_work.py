"""The nodes' own work per lockstep step, without the middleware: CPU µs per step.

    python -m trajstab_ros.bench.node_work [--steps 2000] [--rounds 7] [--scenario q2]

The four real nodes (``nodes.graph.build_graph``, collector off) are built on a Context,
and every publisher of theirs is replaced by a loopback: the CDR bytes go into one FIFO
and are handed, in order, to the raw subscriptions of the same topic in the graph, as an
executor would deliver them (one queue, first in first out). Nothing goes through DDS or
an executor, so what is measured is exactly the nodes' Python per step (the codec, the
pairing, the core's laws and integrator, the bookkeeping), in the thread's CPU time,
which other jobs on a shared machine move far less than the in-process benchmark's wall
time. Printed: the median and every round's µs per step (``--json``: as JSON).

The start-up gating is bypassed (every node's output gate is opened, the plant sends t_0
at once); the run is otherwise the real one: ``test_bench`` checks that its states are
bit-identical to ``core.reference.run_discrete``.
"""
from __future__ import annotations

import argparse
import collections
import json
import statistics
import sys
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

from trajstab_ros.bench.metrics import SCENARIO

WARM_UP = 200  # steps before the first round (caches, first answers: not per-step work)


class Loopback:
    """The graph's nodes with their publishers looped back to their raw subscriptions."""

    def __init__(self, context, parameters: dict[str, dict[str, Any]]) -> None:
        from trajstab_ros.nodes.graph import build_graph

        self.graph = build_graph(context, parameters, collect=False)
        self._queue: collections.deque[tuple[Callable[[bytes], None], bytes]] = \
            collections.deque()
        routes: dict[str, list[Callable[[bytes], None]]] = collections.defaultdict(list)
        for node in self.graph.nodes:
            for subscription in node.subscriptions:
                if subscription.raw:  # typed ones (none on the chain) are left out
                    routes[subscription.topic_name].append(subscription.callback)
        for node in self.graph.nodes:
            for publisher in node.publishers:
                publisher.publish = self._sender(routes.get(publisher.topic_name, []))
            gate = getattr(node, "_output_gate", None)
            if gate is not None:
                gate._open = True  # no discovery to wait for
        self.graph.plant._publish_state()  # t_0

    def _sender(self, callbacks: list[Callable[[bytes], None]]) -> Callable[[Any], None]:
        queue = self._queue

        def publish(data: Any) -> None:
            if isinstance(data, bytes):
                queue.extend((callback, data) for callback in callbacks)
        return publish

    def run(self, steps: int) -> None:
        """Deliver until the plant has taken ``steps`` more steps."""
        plant = self.graph.plant
        target = plant.step_count + steps
        pop = self._queue.popleft
        while plant.step_count < target and not plant.finished:
            callback, data = pop()
            callback(data)


@contextmanager
def loopback_graph(parameters: dict[str, dict[str, Any]], domain_id: int) -> Iterator[Loopback]:
    """A ``Loopback`` of the graph with ``parameters`` on a fresh Context on ``domain_id``
    (its participant is announced there; nothing is published), torn down after."""
    import rclpy

    from trajstab_ros.app.processes import keep_discovery_local

    keep_discovery_local()  # before rclpy (Fast DDS) initialises
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=domain_id)
    try:
        loopback = Loopback(context, parameters)
        try:
            yield loopback
        finally:
            loopback.graph.destroy()
    finally:
        context.try_shutdown()


def preset_parameters(steps: int, scenario: str = SCENARIO, **plant_overrides: Any
                      ) -> dict[str, dict[str, Any]]:
    """The preset's parameters with the plant running ``steps`` steps (of the preset's dt).

    (Here, importing only the core, so that ``bench.ab`` can run this module on an older
    checkout of the package.)"""
    from trajstab_ros.core import scenarios
    from trajstab_ros.core.schema import PLANT

    preset = scenarios.get_scenario(scenario)
    overrides = {"duration": steps * preset.parameters[PLANT]["dt"], **plant_overrides}
    return {node: dict(values) for node, values in
            preset.with_parameters({PLANT: overrides}).parameters.items()}


def measure(steps: int, rounds: int, domain_id: int, scenario: str = SCENARIO
            ) -> list[float]:
    """CPU µs per step of each of ``rounds`` rounds of ``steps`` steps (after a warm-up)."""
    parameters = preset_parameters(WARM_UP + steps * rounds + 1, scenario)
    with loopback_graph(parameters, domain_id) as loopback:
        loopback.run(WARM_UP)
        per_step = []
        for _ in range(rounds):
            start = time.thread_time()
            loopback.run(steps)
            per_step.append((time.thread_time() - start) / steps * 1e6)
        return per_step


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--steps", type=int, default=2000, help="steps per round")
    parser.add_argument("--rounds", type=int, default=7, help="rounds (median reported)")
    parser.add_argument("--scenario", default=SCENARIO, help="preset (default q2)")
    parser.add_argument("--domain-id", type=int, default=None,
                        help="ROS domain of the (silent) Context (default $ROS_DOMAIN_ID or "
                             "one of 201..230)")
    parser.add_argument("--json", action="store_true", help="print JSON")
    args = parser.parse_args(argv)
    if args.steps < 1 or args.rounds < 1:
        print("node_work: --steps and --rounds must be at least 1", file=sys.stderr)
        return 2
    from trajstab_ros.app.processes import DomainError, pick_domain
    from trajstab_ros.bench.metrics import BENCH_DOMAINS
    from trajstab_ros.core import scenarios

    try:
        scenarios.get_scenario(args.scenario)
        domain_id = args.domain_id if args.domain_id is not None else pick_domain(BENCH_DOMAINS)
    except (DomainError, KeyError, ValueError) as error:
        print(f"node_work: {error}", file=sys.stderr)
        return 2
    per_step = measure(args.steps, args.rounds, domain_id, args.scenario)
    median = statistics.median(per_step)
    if args.json:
        print(json.dumps({"scenario": args.scenario, "steps": args.steps,
                          "node_work_us_per_step": median, "rounds": per_step}))
    else:
        print(f"{args.scenario}: the nodes' own work {median:.1f} CPU µs per step (median of "
              f"{args.rounds} rounds of {args.steps}; rounds "
              f"{', '.join(f'{value:.1f}' for value in per_step)})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
