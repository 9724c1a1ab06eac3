"""Rigid-body plant: state, one zero-order-hold step, and what the sensors (topics) see."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class RigidBodyParams:
    """Mass (kg) and inertia (kg·m², 3x3, body frame)."""

    mass: float
    inertia: np.ndarray


@dataclass(frozen=True)
class RigidBodyState:
    """position (m, world), velocity (m/s, world), quaternion (x, y, z, w, body→world, unit),
    angular_velocity (rad/s, body)."""

    position: np.ndarray
    velocity: np.ndarray
    quaternion: np.ndarray
    angular_velocity: np.ndarray


@dataclass(frozen=True)
class Measurement:
    """The state as the topics carry it: position, quaternion (body→world), linear and
    angular velocity both in world. Controllers take this, so the reference loop and the
    ROS graph see the same numbers."""

    position: np.ndarray
    quaternion: np.ndarray
    linear_velocity: np.ndarray
    angular_velocity: np.ndarray


def step(state: RigidBodyState, params: RigidBodyParams, force_world: np.ndarray,
         torque_body: np.ndarray, dt: float) -> RigidBodyState:
    """Advance by dt under constant force (world) and torque (body)."""
    raise NotImplementedError


def measure(state: RigidBodyState) -> Measurement:
    """What plant/pose and plant/twist carry for this state."""
    raise NotImplementedError
