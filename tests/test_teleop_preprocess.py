"""Teleop pre-processing: instruction parsing, orientations, resampling, actions, no-motion filter."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from annotate.sources.teleop.actions import StillTolerance, filter_no_motion, pose_deltas
from annotate.sources.teleop.instruction import InstructionError, parse_instruction
from annotate.sources.teleop.resample import TimestampError, detect_fps, resample
from annotate.rotations import quat_to_rpy, rpy_to_quat, wrap_angle


@pytest.mark.parametrize(
    ("task", "obj1", "position", "obj2"),
    [
        ("place the banana in the green bowl", "banana", "in", "green bowl"),
        ("Place the red cube in the brown bag.", "red cube", "in", "brown bag"),
        ("place the tomato left of the lettuce", "tomato", "left of", "lettuce"),
        ("place the zucchini in front of the green cube", "zucchini", "in front of", "green cube"),
        ("put the tin can to the right of the box", "tin can", "to the right of", "box"),
        ("place the cup  behind   the plate", "cup", "behind", "plate"),
        ("place the spoon next to the bowl", "spoon", "next to", "bowl"),
        ("place the block on top of the red cube", "block", "on top of", "red cube"),
    ],
)
def test_instruction_parses_the_papers_form(task: str, obj1: str, position: str, obj2: str) -> None:
    parsed = parse_instruction(task)
    assert (parsed.obj1, parsed.position, parsed.obj2) == (obj1, position, obj2)


@pytest.mark.parametrize("task", ["wave at the camera", "pick up the banana", "place the banana", "", "place the in the bowl"])
def test_instruction_that_does_not_parse_says_why(task: str) -> None:
    with pytest.raises(InstructionError, match="place the"):
        parse_instruction(task)


def test_wrap_angle_maps_into_half_open_interval() -> None:
    a = np.array([np.pi, -np.pi, 3 * np.pi, 0.1, -0.1 - 2 * np.pi])
    w = wrap_angle(a)
    assert np.all(w >= -np.pi) and np.all(w < np.pi)
    assert np.allclose(np.cos(w), np.cos(a)) and np.allclose(np.sin(w), np.sin(a))


@settings(max_examples=60, deadline=None)
@given(st.floats(-3.1, 3.1), st.floats(-1.5, 1.5), st.floats(-3.1, 3.1))
def test_quaternion_round_trip_gives_back_roll_pitch_yaw(roll: float, pitch: float, yaw: float) -> None:
    rpy = np.array([[roll, pitch, yaw]])
    q = rpy_to_quat(rpy)
    assert np.allclose(np.linalg.norm(q, axis=1), 1.0)
    assert np.allclose(quat_to_rpy(q), rpy, atol=1e-6)
    assert np.allclose(quat_to_rpy(-q * 3.0), rpy, atol=1e-6)  # sign and scale do not matter


def test_zero_quaternion_is_refused() -> None:
    with pytest.raises(ValueError, match="row 1"):
        quat_to_rpy(np.array([[0, 0, 0, 1.0], [0, 0, 0, 0]]))


def test_resample_60_to_10_takes_every_sixth_row_of_a_regular_clock() -> None:
    t = np.arange(600) / 60.0
    r = resample(t, 10.0)
    assert np.array_equal(r.rows, np.arange(0, 600, 6))
    assert r.fps_in == pytest.approx(60.0)


def test_resample_follows_a_jittered_clock_with_a_dropped_frame() -> None:
    rng = np.random.default_rng(0)
    t = np.arange(1200) / 60.0 + rng.uniform(-0.004, 0.004, 1200)
    t = np.delete(t, 500)  # a dropped frame
    r = resample(t, 10.0)
    assert detect_fps(t) == pytest.approx(60.0, rel=0.01)
    ticks = t[0] + np.arange(len(r.rows)) / 10.0
    assert np.all(np.abs(t[r.rows] - ticks) <= 1 / 60.0)  # the nearest row to each tick
    assert np.all(np.diff(r.rows) > 0)


def test_resample_refuses_bad_clocks() -> None:
    t = np.arange(100) / 60.0
    swapped = t.copy()
    swapped[[40, 41]] = swapped[[41, 40]]
    with pytest.raises(TimestampError, match="not strictly increasing: row 41"):
        resample(swapped, 10.0)
    with pytest.raises(TimestampError, match="jump by 2.000 s"):
        resample(np.concatenate([t, t[-1] + 2.0 + t]), 10.0)
    with pytest.raises(TimestampError, match="--fps-in is 30"):
        resample(t, 10.0, fps_in=30.0)
    with pytest.raises(TimestampError, match="cannot resample up"):
        resample(np.arange(100) / 5.0, 10.0)


def _poses(n: int, rng: np.random.Generator) -> np.ndarray:
    pose = np.cumsum(rng.normal(0, 0.003, size=(n, 6)), axis=0)
    pose[:, 3:] = wrap_angle(pose[:, 3:] + np.pi)
    return pose


def test_no_motion_filter_drops_exact_stretches_and_keeps_the_chain_exact() -> None:
    rng = np.random.default_rng(1)
    pose = _poses(60, rng)
    pose[20:30] = pose[19]  # exact no-motion: steps 19..28 do not move
    pose[50:] = pose[49]
    grip = np.ones(60)
    steps = filter_no_motion(pose, grip, 1.0 - grip)
    assert steps.filtered == 10 + 10
    assert len(steps.actions) == 59 - 20
    obs = pose[steps.observations]
    recon = obs[:1, :3] + np.cumsum(steps.actions[:, :3], axis=0)
    assert np.allclose(recon, obs[1:, :3])  # p[next kept] = p[kept] + dx, exactly chained
    assert np.all(np.abs(steps.actions[:, :6]).max(axis=1) > StillTolerance().still_m)


def test_a_grasp_with_the_arm_at_rest_is_not_a_no_motion_step() -> None:
    pose = np.zeros((10, 6))
    pose[:, 0] = np.r_[np.arange(4) * 0.01, np.full(3, 0.03), 0.04, 0.05, 0.06]
    grip = np.r_[np.ones(4), 0.7, 0.4, 0.4, 0.4, 0.4, 0.4]
    steps = filter_no_motion(pose, grip, 1.0 - grip)
    kept = steps.observations[:-1]
    assert 3 in kept and 4 in kept  # the gripper closes on steps 3 -> 4 -> 5
    assert 5 not in kept  # arm and gripper both still
    assert steps.actions[list(kept).index(4), 6] == pytest.approx(0.4)  # gripper: absolute, of the next step


def test_dphi_is_wrapped_across_plus_minus_pi() -> None:
    pose = np.zeros((2, 6))
    pose[:, 5] = np.deg2rad([179.0, -179.0])
    pose[:, 3] = [np.pi - 0.001, -np.pi + 0.001]
    d = pose_deltas(pose)
    assert d[0, 5] == pytest.approx(np.deg2rad(2.0))
    assert d[0, 3] == pytest.approx(0.002)
