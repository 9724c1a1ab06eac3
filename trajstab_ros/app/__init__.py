"""The application: the ``trajstab`` command and what it is made of (above core, contract,
nodes and bag; nothing below imports it).

- ``cli``: argument parsing, the ``run`` / ``report`` / ``plot`` / ``compare`` / ``bench``
  commands;
- ``provenance``: the run record a bag carries (``contract.run_record``), ``run --from``;
  ``compare``: two runs side by side;
- ``overrides``: scenario (preset or ROS parameter file), ``--params``, ``-p`` overrides;
- ``engines``: ``run_ros`` (the four nodes and the recorder in one process, lockstep) and
  ``run_reference`` (``core.reference.run_discrete``), SIGINT/SIGTERM as interrupts;
- ``rundir``: the run's output directory (bag, figures, summary.json);
- ``runbag``: a reference run written as the graph's topics, any bag read back as series;
- ``analysis``: per-segment tracking metrics (ROS-free); ``report``: a bag's report;
- ``plot``: the seed's figures; ``progress``, ``console``: status line and text tables
  (rich); ``errors``: exit codes;
- ``processes``: DDS hygiene, ROS domains, node processes (shared with the bench and the
  tests); ``docs``: the generated tables of docs/parameters.md and docs/ARCHITECTURE.md;
- ``launch_plan``: what ``launch/sim.launch.py`` starts for its arguments (no launch, no
  rclpy: unit-tested without the ROS 2 tools).
"""
