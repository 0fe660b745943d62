"""The simulated camera: exact frames, honest noise, seeds."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ax12lab.model import ServoParams
from ax12lab.sim.camera import (
    applied_voltage,
    frame_times,
    record_position_step,
    record_voltage_step,
)

P = ServoParams(A=0.1, B=2.2)


@pytest.mark.parametrize("fps", [200.0, 237.0, 60.0])
def test_open_loop_frames_match_the_closed_form_at_any_fps(fps: float) -> None:
    rec = record_voltage_step(P, 8.0, fps=fps, noise_deg=0.0, pre_s=0.0)
    v = rec.metadata["voltage_applied_v"]
    t = rec.t
    exact = (v / P.B) * (t + P.tau_s * np.expm1(-t / P.tau_s))
    assert np.max(np.abs(rec.q - exact)) < 1e-12
    assert rec.t[1] - rec.t[0] == pytest.approx(1 / fps)


def test_pwm_rounds_the_voltage() -> None:
    v = applied_voltage(ServoParams.paper(), 8.0)
    assert v != 8.0 and abs(v - 8.0) <= 12.15 / 1023 / 2
    assert applied_voltage(ServoParams.paper(), 8.0, quantize=False) == 8.0
    assert applied_voltage(ServoParams.paper(), 20.0, quantize=False) == 12.15


def test_noise_is_gaussian_of_the_asked_size_and_seeded() -> None:
    a = record_voltage_step(P, 8.0, noise_deg=0.3, seed=5, duration=2.0)
    b = record_voltage_step(P, 8.0, noise_deg=0.3, seed=5, duration=2.0)
    c = record_voltage_step(P, 8.0, noise_deg=0.3, seed=6, duration=2.0)
    assert np.array_equal(a.q, b.q)
    assert not np.array_equal(a.q, c.q)
    err = np.degrees(a.q - a.q_true)
    assert np.std(err) == pytest.approx(0.3, rel=0.1)
    assert abs(np.mean(err)) < 0.05


def test_camera_quantisation_rounds_to_its_resolution() -> None:
    rec = record_voltage_step(P, 8.0, noise_deg=0.0, quantize_deg=0.5)
    steps = np.degrees(rec.q) / 0.5
    assert np.allclose(steps, np.round(steps), atol=1e-9)
    assert np.max(np.abs(np.degrees(rec.q - rec.q_true))) <= 0.25 + 1e-9


def test_frames_before_the_command_show_rest() -> None:
    rec = record_position_step(P.replace(kp=50, kd=0.5), math.radians(20), noise_deg=0.0, q0=0.5)
    assert np.all(rec.q[rec.t <= 0] == 0.5)
    assert rec.t[0] == pytest.approx(-0.05)
    assert abs(rec.q[-1] - math.radians(20)) < 2 * P.position_resolution_rad


def test_bad_camera_settings() -> None:
    with pytest.raises(ValueError, match="fps"):
        frame_times(0.0, 1.0)
    with pytest.raises(ValueError, match="outside"):
        record_position_step(P, 7.0)
    with pytest.raises(ValueError, match="noise_deg"):
        record_voltage_step(P, 8.0, noise_deg=-1.0)
