"""``ax12lab sim record``: camera recordings from the simulator, through the real CLI."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from ax12lab.cli import cli
from ax12lab.model import ServoParams
from ax12lab.recording import read_recording

BIN = Path(sys.executable).parent / "ax12lab"


def _run(*args: str):
    return CliRunner().invoke(cli, list(args), catch_exceptions=False)


def test_record_step_writes_csv_and_sidecar(tmp_path: Path) -> None:
    out = tmp_path / "step.csv"
    r = _run("sim", "record", "step", "--voltage", "8", "--fps", "100", "-o", str(out))
    assert r.exit_code == 0, r.output
    assert "8.0050 V applied" in r.output
    rec = read_recording(out, required=("t", "q"))
    assert rec["t"][0] == pytest.approx(-0.05)
    assert rec["t"][-1] == pytest.approx(0.6)
    assert np.allclose(np.diff(rec["t"]), 0.01)
    meta = json.loads(out.with_suffix(".json").read_text())
    assert meta["complete"] is True
    assert meta["fps"] == 100.0
    assert meta["params"]["A"] == ServoParams.paper().A
    assert out.read_text().splitlines()[0] == "t,q"


def test_record_position_step_from_any_params_and_seed(tmp_path: Path) -> None:
    pfile = tmp_path / "p.json"
    ServoParams(A=0.1, B=2.2, kp=50, kd=0.6).save(pfile)
    outs = []
    for seed in ("1", "1", "2"):
        out = tmp_path / f"p{len(outs)}.csv"
        r = _run(
            "sim",
            "record",
            "position-step",
            "--target-deg",
            "15",
            "--params",
            str(pfile),
            "--seed",
            seed,
            "--noise-deg",
            "0.05",
            "-o",
            str(out),
            "--json",
        )
        assert r.exit_code == 0, r.output
        assert json.loads(r.output)["target_rad"] == pytest.approx(math.radians(15))
        outs.append(read_recording(out)["q"])
    assert np.array_equal(outs[0], outs[1])
    assert not np.array_equal(outs[0], outs[2])
    assert abs(outs[0][-1] - math.radians(15)) < math.radians(1)


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["step", "--voltage", "0"], "--voltage"),
        (["step", "--voltage", "20"], "beyond the supply"),
        (["step", "--voltage", "8", "--fps", "0"], "--fps"),
        (["step", "--voltage", "8", "--noise-deg", "-1"], "--noise-deg"),
        (["step", "--voltage", "8", "--duration", "-1"], "--duration"),
        (["position-step", "--target-deg", "400"], "outside the servo's range"),
    ],
)
def test_bad_options_exit_2_with_one_line(tmp_path: Path, args: list[str], message: str) -> None:
    r = CliRunner().invoke(cli, ["sim", "record", *args, "-o", str(tmp_path / "x.csv")])
    assert r.exit_code == 2
    assert message in r.output
    assert r.output.startswith("error: ")
    assert len(r.output.strip().splitlines()) == 1
    assert not (tmp_path / "x.csv").exists()


@pytest.mark.timeout(60)
def test_real_binary_bad_params_file(tmp_path: Path) -> None:
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    p = subprocess.run(
        [
            str(BIN),
            "sim",
            "record",
            "step",
            "--voltage",
            "8",
            "--params",
            str(bad),
            "-o",
            str(tmp_path / "s.csv"),
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert p.returncode == 2
    assert p.stderr.startswith("error: params file")
    assert "Traceback" not in p.stderr
    assert len(p.stderr.strip().splitlines()) == 1
