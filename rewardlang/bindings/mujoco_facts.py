"""Ranges of MjData fields that MuJoCo itself guarantees, shared by both env kinds.

Rotation matrices and unit quaternions have entries in [-1, 1] (MuJoCo computes them in floating
point, so an entry can exceed 1 in magnitude by an ulp: `rotation` reads them clipped, which makes
the range exact and moves a value by ~1e-16 at most); a sensor with `cutoff` > 0 is
clamped by MuJoCo after it is computed (engine_sensor.c, apply_cutoff: a real-valued sensor to
[-cutoff, cutoff], a positive one to at most cutoff). Joint positions get no range: MuJoCo does
not hard-enforce joint limits. The control's range comes from the action, so the bindings add it.
"""

from __future__ import annotations

import numpy as np

ROTATIONS = ("xmat", "ximat", "geom_xmat", "site_xmat", "cam_xmat", "xquat")


def rotation(get):
    """A getter of rotation-matrix or unit-quaternion entries, clipped to their range [-1, 1]."""
    return lambda: np.clip(get(), -1.0, 1.0)


def field_bounds(model, field: str) -> tuple:
    """(low, high) of `data.<field>`, flat over its rows or one bound for all; +-inf where unknown."""
    if field in ROTATIONS:
        return -1.0, 1.0
    if field == "sensordata":
        return sensor_bounds(model)
    return -np.inf, np.inf


def sensor_bounds(model) -> tuple[np.ndarray, np.ndarray]:
    import mujoco

    low, high = np.full(model.nsensordata, -np.inf), np.full(model.nsensordata, np.inf)
    for i in range(model.nsensor):
        cutoff, datatype = model.sensor_cutoff[i], model.sensor_datatype[i]
        rows = slice(model.sensor_adr[i], model.sensor_adr[i] + model.sensor_dim[i])
        if cutoff > 0 and datatype == mujoco.mjtDataType.mjDATATYPE_REAL:
            low[rows], high[rows] = -cutoff, cutoff
        elif cutoff > 0 and datatype == mujoco.mjtDataType.mjDATATYPE_POSITIVE:
            high[rows] = cutoff
    return low, high


def ctrl_bounds(model, action_low: np.ndarray, action_high: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """`data.ctrl` is the action (checked against its bounds at each step) where the env sets
    the one to the other, so also within `actuator_ctrlrange` of limited actuators."""
    if np.shape(action_low) != (model.nu,):
        return -np.inf, np.inf
    limited = model.actuator_ctrllimited.astype(bool)
    low = np.where(limited, model.actuator_ctrlrange[:, 0], -np.inf)
    high = np.where(limited, model.actuator_ctrlrange[:, 1], np.inf)
    return np.maximum(low, action_low), np.minimum(high, action_high)
