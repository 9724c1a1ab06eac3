"""``trajstab bench``: how fast the ROS graph runs, against the middleware floor and the
monolithic loop, and what recording costs. Q2 preset, 1 kHz, unless stated.

Modules: ``metrics`` (the figures, sizes, samples), ``harness`` (Context, executor and
domain per case, the lockstep rate), ``floor`` (the bare-node graph), ``cases`` (the
in-process cases and bag writing), ``multiprocess`` (the cases with node processes),
``run`` (rounds, the JSON document), ``table`` (the printed table), ``cli`` (options,
``main``), ``profile_step`` (where a step's time goes, py-spy), ``node_work`` (the nodes'
own CPU per step with the middleware looped out), ``ab`` (interleaved A/B of checkouts in
CPU µs per step).

Cases (JSON field names):
- ``monolithic_steps_per_s``: ``core.reference.run_discrete``, no ROS (and
  ``monolithic_cpu_steps_per_s``: the same run in its thread's CPU time).
- ``floor_steps_per_s``: the same topic graph (same message types, QoS, fan-out, lockstep
  pairing by stamp) with bare nodes that compute nothing: the cost of the middleware alone.
- ``lockstep_inprocess_steps_per_s``: the four real nodes in one process, one executor.
- ``lockstep_multiprocess_steps_per_s``: the four console scripts as four processes
  (``--params-file config/q2.yaml`` plus ``-p`` overrides); timed from the plant/pose
  stamps received here (the plant waits for this listener too, so none is missed).
- ``recording_overhead``: wall time of the in-process run with a Recorder on every
  contract topic divided by the same run without (same round, same steps); the recorder
  taps the per-step topics from the graph's publishers, as ``trajstab run`` does
  (``Recorder.tap``). ``recording_dds_overhead``: the same with the recorder receiving
  everything through its DDS subscriptions (as it does for a graph in other processes).
- ``live_overhead``: the same ratio for the live view (``bench.live``: the live_view node
  on its own thread, a Foxglove viewer in another process subscribed to the topics of
  ``foxglove/trajstab.json``), against the same graph started the same way (after
  discovery settled); ``live_all_overhead`` with the viewer on every channel.
- ``realtime_latency_p99_ms``, ``realtime_missed_deadline_ratio``: the plant in realtime
  mode at 500 Hz (dt = 2 ms, so simulated time = wall time), the three controllers as
  processes; the plant runs in this process so the measurement window excludes start-up.
  Latency: from publishing the state t_k to the arrival at the plant of the force for t_k;
  missed: share of ticks stepped with a force not computed for the previous state.
- ``bag_write_msgs_per_s``: ``BagWriter.write`` of the chain's serialized messages.
- ``floor_over_inprocess``, ``monolithic_over_inprocess``: ratios, taken per round (both
  runs close in time on a shared machine) and reported as the median over rounds.
- ``inprocess_over_raw_floor``: the in-process lockstep rate over the raw floor's (issue
  14: the nodes' own work against the middleware's; 0.5 = as much again as the middleware).
- ``monolithic_speedup_vs_baseline``: the monolithic loop's CPU-time rate over the baseline
  commit's (``bench.baseline``), which each round measures in a child interpreter from the
  commit's source when the package runs from a git checkout that holds it
  (``baseline_monolithic_cpu_steps_per_s``); otherwise over the figure recorded in
  ``bench.baseline`` from another machine. ``settings.baseline.source`` says which.
The in-process cases run under each executor tried (EventsExecutor, which the node
executables use and which the top-level fields report, and SingleThreadedExecutor);
results are under ``executors``.

Each case runs ``--repeats`` times, round-robin (round r runs every case once), so slow
phases of a shared machine hit all cases alike. Printed: a table of medians; written: JSON
(``--out``, default ``runs/bench.json``). ``--quick``: every case briefly (smoke test).

DDS hygiene (``app.processes``): ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST is set before
rclpy initialises; the domain is ``--domain-id``, else $ROS_DOMAIN_ID, else one of
201..230; the multi-process cases use the next two domains (one each).
"""
from __future__ import annotations

from trajstab_ros.bench.cli import main

__all__ = ["main"]
