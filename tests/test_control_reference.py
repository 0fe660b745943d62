"""References: analytic derivatives, shapes, validation."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ax12lab.control.metrics import fit_sine
from ax12lab.control.reference import Harmonics, Sine


def _numeric_derivative(f, t, h=1e-6):
    return (f(t + h) - f(t - h)) / (2 * h)


def test_sine_is_the_papers_reference():
    ref = Sine.paper()
    t = np.linspace(0, 1, 101)
    expected = math.radians(5) * np.sin(2 * math.pi * 5 * t) + math.radians(150)
    np.testing.assert_allclose(ref.q(t), expected, rtol=0, atol=1e-15)
    assert ref.bounds() == pytest.approx((math.radians(145), math.radians(155)))


@pytest.mark.parametrize(
    "ref",
    [
        Sine(3.0, 0.2, 1.0, phase_rad=0.7),
        Harmonics.gait(1.3).joint(4),
    ],
)
def test_derivatives_match_finite_differences(ref):
    t = np.linspace(0.0, 2.0, 37)
    np.testing.assert_allclose(ref.dq(t), _numeric_derivative(ref.q, t), rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(ref.ddq(t), _numeric_derivative(ref.dq, t), rtol=1e-6, atol=1e-5)


def test_harmonics_shapes_and_periodicity():
    g = Harmonics.gait(0.8)
    assert g.n_joints == 6
    t = np.linspace(0, 3, 50)
    assert g.q(t).shape == (50, 6)
    assert g.q(0.25).shape == (6,)
    np.testing.assert_allclose(g.q(t), g.q(t + 1 / 0.8), atol=1e-12)
    # The right leg's fundamental is half a stride behind the left leg's.
    tt = np.linspace(0, 5 / 0.8, 2000, endpoint=False)
    left = fit_sine(tt, g.q(tt)[:, 0], 0.8)
    right = fit_sine(tt, g.q(tt)[:, 3], 0.8)
    assert abs(abs(left.phase_rad - right.phase_rad) - math.pi) < 1e-9
    np.testing.assert_allclose(
        g.dq(t)[:, 2], _numeric_derivative(lambda s: g.q(s)[..., 2], t), rtol=1e-6, atol=1e-6
    )


def test_harmonics_two_harmonics_by_hand():
    h = Harmonics(2.0, [[0.1, 0.05]], [[0.0, 1.0]], [1.5])
    t = 0.123
    w = 2 * math.pi * 2.0
    q = 1.5 + 0.1 * math.sin(w * t) + 0.05 * math.sin(2 * w * t + 1.0)
    assert float(h.q(t)[0]) == pytest.approx(q, abs=1e-15)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"freq_hz": 0.0}, "freq_hz"),
        ({"freq_hz": math.nan}, "freq_hz"),
        ({"amplitude_rad": -0.1}, "amplitude_rad"),
        ({"offset_rad": math.inf}, "offset_rad"),
    ],
)
def test_sine_rejects_bad_values(kwargs, match):
    with pytest.raises(ValueError, match=match):
        Sine(**kwargs)


def test_harmonics_rejects_mismatched_shapes():
    with pytest.raises(ValueError, match="phases_rad"):
        Harmonics(1.0, [[0.1, 0.2]], [[0.0]])
    with pytest.raises(ValueError, match="offsets_rad"):
        Harmonics(1.0, [[0.1], [0.2]], offsets_rad=[1.0])
    with pytest.raises(ValueError, match="joint index"):
        Harmonics.gait().joint(6)
