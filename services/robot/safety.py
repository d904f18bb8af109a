"""Motion safety in one place, for every motion backend (the MuJoCo world's and a real
robot's): what a command must satisfy before anything moves. A command that breaks a limit is
refused with the reason; nothing is clamped into the limits.

- every number in a command finite (`check_finite`);
- every commanded tool point inside the workspace box, the table and its cardboard strips plus
  WORKSPACE_MARGIN on each side, no lower than the floor (the table top plus the cable's
  radius: the tool point of a grasp is the cable's centre line) and no higher than ARM_Z_MAX,
  and within its arm's joint limits: the YuMi's IK (services/robot/ik.py) finds joints within
  limits that put the tool there pointing down (`check_point`);
- gripper speeds within MAX_SPEED (`check_speed`), the wrist's rate within MAX_WRIST_RATE
  (`check_wrist`), the grippers no farther apart than MAX_SEPARATION (`check_separation`).
"""
from __future__ import annotations

import math

import msgspec
import numpy as np

from services.robot import ARM_Z_MAX, MAX_SEPARATION, MAX_SPEED, MAX_WRIST_RATE, TABLE_HALF_X, TABLE_HALF_Y, \
    TABLE_TOP_Z, WORKSPACE_MARGIN, arm_index, ik, in_workspace

CABLE_RADIUS = 0.0035  # the 7 mm cable's
FLOOR_Z = TABLE_TOP_Z + CABLE_RADIUS


class Unsafe(ValueError):
    """A command that breaks a limit of motion safety; the message says which."""


def _numbers(value, path: str):
    """(path, number) for every number inside a command's field."""
    if isinstance(value, bool) or value is None or isinstance(value, str):
        return
    if isinstance(value, (int, float)):
        yield path, value
    elif isinstance(value, (list, tuple)):
        for i, v in enumerate(value):
            yield from _numbers(v, f"{path}[{i}]")
    elif isinstance(value, dict):
        for k, v in value.items():
            yield from _numbers(v, f"{path}.{k}")
    elif isinstance(value, msgspec.Struct):
        for f in value.__struct_fields__:
            yield from _numbers(getattr(value, f), f"{path}.{f}" if path else f)


def check_finite(cmd: msgspec.Struct) -> None:
    """Every number in the command finite (a NaN passes every comparison: refuse it first)."""
    for path, v in _numbers(cmd, ""):
        if not math.isfinite(v):
            raise Unsafe(f"{path} is {v}: not a finite number")


def check_point(arm: str, xyz, what: str) -> np.ndarray:
    """The commanded tool point `xyz` for `arm`, as an array, or Unsafe saying why not."""
    p = np.asarray(xyz, float)
    if p.shape != (3,) or not np.isfinite(p).all():
        raise Unsafe(f"{what} {xyz!r} is not a finite (x, y, z)")
    r = np.round(p, 3).tolist()
    if not in_workspace(p):
        raise Unsafe(f"{what} {r} is past the workspace (the table, |x| <= {TABLE_HALF_X} m and |y| <= "
                     f"{TABLE_HALF_Y} m, plus {WORKSPACE_MARGIN} m)")
    if p[2] < FLOOR_Z - 1e-9:
        raise Unsafe(f"{what} {r} is below the floor (z >= {FLOOR_Z} m: the table top plus the cable's radius)")
    if p[2] > ARM_Z_MAX:
        raise Unsafe(f"{what} {r} is above the arms' {ARM_Z_MAX} m")
    why = ik.check(arm_index(arm), p)
    if why is not None:
        raise Unsafe(f"{what} {why}")
    return p


def check_speed(speed: float, what: str = "speed") -> None:
    if not (math.isfinite(speed) and 0.0 < speed <= MAX_SPEED):
        raise Unsafe(f"{what} {speed} m/s outside (0, {MAX_SPEED}] m/s")


def check_wrist(amplitude: float, frequency: float) -> None:
    """A sinusoidal wrist motion of `amplitude` rad at `frequency` Hz: its peak rate
    2 pi f |a| within MAX_WRIST_RATE."""
    if not (math.isfinite(amplitude) and math.isfinite(frequency)) or frequency < 0:
        raise Unsafe(f"wrist motion {amplitude} rad at {frequency} Hz is not a finite, non-negative frequency")
    rate = 2 * math.pi * frequency * abs(amplitude)
    if rate > MAX_WRIST_RATE + 1e-9:
        raise Unsafe(f"wrist motion {amplitude} rad at {frequency} Hz peaks at {rate:.2f} rad/s, over the wrist's "
                     f"{MAX_WRIST_RATE} rad/s")


def check_wrist_rate(rate: float) -> None:
    if not (math.isfinite(rate) and 0.0 < rate <= MAX_WRIST_RATE):
        raise Unsafe(f"wrist rate {rate} rad/s outside (0, {MAX_WRIST_RATE}] rad/s")


def check_separation(separation: float) -> None:
    if not (math.isfinite(separation) and 0.0 < separation <= MAX_SEPARATION):
        raise Unsafe(f"separation {separation} m outside (0, {MAX_SEPARATION}] m")
