"""The servo model: parameters derived from the paper's raw numbers, analysis, JSON."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from ax12lab.model import (
    ParamsError,
    ServoParams,
    closed_loop_poles,
    damping_ratio,
    frequency_response,
    natural_frequency,
    step_demand,
)


def test_paper_parameters_are_derived_from_the_raw_step() -> None:
    p = ServoParams.paper()
    assert round(p.B, 4) == 1.7505
    assert round(p.A, 4) == 0.0700
    assert (p.kp, p.kd, p.supply_v) == (80.0, 0.3, 12.15)
    full = ServoParams.from_step_measurement(8.0, 4.57, 0.04)
    assert full.B == pytest.approx(8.0 / 4.57, rel=1e-15)
    assert full.A == pytest.approx(8.0 / 4.57 * 0.04, rel=1e-15)


def test_poles_match_the_paper_to_four_decimals() -> None:
    poles = closed_loop_poles(ServoParams.paper())
    assert [round(poles[0].real, 4), round(poles[0].imag, 4)] == [-14.6464, 30.4687]
    assert [round(poles[1].real, 4), round(poles[1].imag, 4)] == [-14.6464, -30.4687]


def test_natural_frequency_and_damping_are_consistent_with_the_poles() -> None:
    p = ServoParams.paper()
    poles = closed_loop_poles(p)
    wn = natural_frequency(p)
    zeta = damping_ratio(p)
    assert abs(poles[0]) == pytest.approx(wn, rel=1e-12)
    assert -poles[0].real == pytest.approx(zeta * wn, rel=1e-12)


def test_ten_degree_step_demands_13_96_volts_and_saturates() -> None:
    d = step_demand(ServoParams.paper(), 0.1745)
    assert round(d.voltage_v, 2) == 13.96
    assert d.saturates
    assert not step_demand(ServoParams.paper(), math.radians(5)).saturates


def test_internal_loop_at_5hz_amplifies_and_lags() -> None:
    fr = frequency_response(ServoParams.paper(), 5.0)
    assert fr.amplitude_ratio[0] == pytest.approx(1.233, abs=2e-3)
    assert fr.phase_lag_deg[0] == pytest.approx(73.7, abs=0.1)
    # The paper's feedforward loop is exactly 1 in the ideal continuous model.
    ff = frequency_response(ServoParams.paper(), np.array([0.5, 5.0, 20.0]), "feedforward")
    np.testing.assert_allclose(ff.response, 1.0, atol=1e-12)
    delayed = frequency_response(ServoParams.paper(), 5.0, "feedforward", delay_s=0.01)
    assert delayed.phase_lag_deg[0] == pytest.approx(18.0, abs=1e-9)


def test_json_round_trip(tmp_path) -> None:
    p = ServoParams.paper().replace(coulomb_v=0.4, kp=70.0)
    path = tmp_path / "p.json"
    p.save(path)
    assert ServoParams.load(path) == p


@pytest.mark.parametrize(
    ("field", "value", "fragment"),
    [
        ("A", 0.0, "A = 0.0"),
        ("B", -1.0, "B = -1.0"),
        ("kp", -3.0, "kp = -3.0"),
        ("kd", math.nan, "kd = nan"),
        ("supply_v", math.inf, "supply_v"),
    ],
)
def test_non_physical_parameters_are_rejected_naming_the_field(field, value, fragment) -> None:
    with pytest.raises(ParamsError, match=fragment.replace(".", r"\.")) as info:
        ServoParams.paper().replace(**{field: value})
    assert "must be" in str(info.value)


@pytest.mark.parametrize(
    ("text", "fragment"),
    [
        ("{not json", "not valid JSON"),
        ("[1, 2]", "must be a JSON object"),
        ('{"A": 0.07}', "'B' is missing"),
        ('{"A": 0.07, "B": 1.75, "kq": 3}', "unknown params field"),
        ('{"A": "big", "B": 1.75}', "'A' must be a number"),
    ],
)
def test_malformed_params_files_say_what_is_wrong(tmp_path, text, fragment) -> None:
    path = tmp_path / "bad.json"
    path.write_text(text)
    with pytest.raises(ParamsError, match=fragment):
        ServoParams.load(path)


def test_missing_params_file() -> None:
    with pytest.raises(ParamsError, match="cannot read params file"):
        ServoParams.load("/nonexistent/params.json")


def test_saved_file_is_plain_json(tmp_path) -> None:
    path = tmp_path / "p.json"
    ServoParams.paper().save(path)
    data = json.loads(path.read_text())
    assert data["A"] == 0.07 and data["B"] == 1.7505
