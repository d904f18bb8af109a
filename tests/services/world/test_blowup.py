"""The world notices a physics blow-up (real MuJoCo, no reset needed): MuJoCo's bad-state
warnings, which come with MuJoCo resetting the cable to a straight line, and a velocity no cell
could give a cable."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402
import pytest  # noqa: E402

from services.world.world import MAX_SANE_SPEED, Unstable, World  # noqa: E402


@pytest.fixture
def world():
    w = World()
    w.step(50)  # the cable falls onto the table from the model's pose: real steps, no blow-up
    return w


def test_a_huge_velocity_is_mujocos_bad_qvel_and_reset(world):
    world.kick = 1e12
    with pytest.raises(Unstable) as e:
        world.step(40)
    assert "mjWARN_BADQVEL" in str(e.value) and "reset" in str(e.value)
    assert world.sim_time < 0.1  # MuJoCo reset the data: what the world shows is no longer the cable's state


def test_a_velocity_no_cell_gives_a_cable_is_a_blow_up(world):
    world.kick = 10 * MAX_SANE_SPEED  # finite, under MuJoCo's own limit
    with pytest.raises(Unstable) as e:
        world.step(1)
    assert "m/s" in str(e.value)


def test_a_nan_position_is_mujocos_bad_qpos(world):
    world.data.qpos[7] = np.nan
    with pytest.raises(Unstable) as e:
        world.step(5)
    assert "mjWARN_BADQPOS" in str(e.value)


def test_steps_after_a_blow_up_are_looked_at_afresh(world):
    world.kick = 1e12
    with pytest.raises(Unstable):
        world.step(5)
    world.step(25)  # the warning counted already is not a new blow-up
    world.check_stable()
