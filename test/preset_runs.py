"""Preset loops and the long q1 run, shared by test modules (each run computed once per session).

The q1 preset switches φ1 → φ2 → φ3 at 60 s and 80 s; its states near and after the 80 s
switch are what the stiff-segment tests start from and what the per-path claims are measured
on. 83 s of the discrete loop (≈ 5 s wall) is the shortest run that holds 60 s on φ1, the
20 s on the line and 3 s on φ3 (after which q̇ − v̄ is down to e^(−7·3) ≈ 1e-9 of its jump at
the switch).
"""
from __future__ import annotations

import functools
from collections.abc import Mapping
from typing import Any

import numpy as np

from trajstab_ros.core import config, reference, scenarios

Q1_RUN_DURATION = 83.0  # s


def preset_parameters(name: str, overrides: Mapping[str, Mapping[str, Any]] | None = None
                      ) -> dict[str, dict[str, Any]]:
    """A preset's per-node parameters with {node: {name: value}} overrides."""
    scenario = scenarios.get_scenario(name).with_parameters(overrides or {})
    return {node: dict(values) for node, values in scenario.parameters.items()}


def preset_loop(name: str, overrides: Mapping[str, Mapping[str, Any]] | None = None
                ) -> config.LoopConfig:
    """The closed loop of a preset with overrides."""
    return config.loop_config_from_parameters(preset_parameters(name, overrides))


@functools.cache
def q1_run() -> reference.Run:
    """The q1 preset (seed's gains, 1 kHz, no saturation) over its first 83 s."""
    return reference.run_discrete(preset_loop("q1"), Q1_RUN_DURATION)


def sample_at(run: reference.Run, t: float) -> int:
    """Index of the sample at time t (s), which must be a sample time of the run."""
    index = int(np.searchsorted(run.t, t - 1e-9))
    assert abs(run.t[index] - t) < 1e-9, (t, run.t[index])
    return index


def window(run: reference.Run, start: float, end: float) -> reference.Run:
    """The samples with start <= t < end."""
    return run.slice((run.t >= start - 1e-9) & (run.t < end - 1e-9))
