"""nnhfc compare: what the NN buys over learning-off, and how close it gets to computed torque."""

import json
import struct
import subprocess
import sys

import pytest

from ssp.package import SSP_NAME


def png_size(path):
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n", f"{path.name} is not a PNG"
    width, height = struct.unpack(">II", data[16:24])
    return width, height, len(data)


def run_compare(dist, out, *args):
    r = subprocess.run([sys.executable, "-m", "nnhfc.cli", "compare", str(dist / SSP_NAME), *args,
                        "--out", str(out)], capture_output=True, text=True, timeout=1800)
    assert r.returncode == 0, r.stderr
    return json.loads((out / "compare.json").read_text())["cases"], r.stdout


@pytest.mark.slow
def test_default_scenario_comparison(dist, tmp_path):
    out = tmp_path / "cmp"
    cases, stdout = run_compare(dist, out)
    nn, off, ct = cases["nn"], cases["learning_off"], cases["computed_torque"]
    assert off["max_abs_e"] / nn["max_abs_e"] >= 20
    assert ct["max_abs_e"] <= nn["max_abs_e"]
    # same force error within 20 %: the NN never learns the normal part of f
    assert abs(nn["rms_lambda_err"] - off["rms_lambda_err"]) <= 0.2 * off["rms_lambda_err"]
    assert ct["rms_lambda_err"] * 5 <= nn["rms_lambda_err"]
    # the JSON carries every figure of the printed table
    for key in ("max_abs_e", "rms_e", "rms_lambda_err", "rms_tau", "max_abs_tau", "W_norm_final",
                "V_norm_final"):
        assert all(key in c for c in cases.values())
    assert f"{nn['max_abs_e']:.4g}" in stdout
    for name in ("tracking_error", "contact_force", "torques", "weight_norms", "tip_path"):
        w, h, size = png_size(out / f"{name}.png")
        assert 400 <= w <= 3000 and 300 <= h <= 3000 and size > 10_000, (name, w, h, size)
    report = (out / "report.md").read_text()
    assert "![Tracking error](tracking_error.png)" in report
    assert "tuned by L r alone" in report
    assert (out / "compare.csv").read_text().count("\n") == 4


@pytest.mark.slow
@pytest.mark.parametrize("variant", ["ThreeLinkWall", "TwoLinkCircle"])
def test_second_scenarios_nn_beats_learning_off(dist, tmp_path, variant):
    """Shortened to 10 s (figures over 5-10 s) to keep the suite fast."""
    cases, _ = run_compare(dist, tmp_path / variant, "--variant", variant, "--stop", "10")
    assert cases["learning_off"]["max_abs_e"] / cases["nn"]["max_abs_e"] >= 10


def test_compare_rejects_bad_input_in_one_line(dist, tmp_path):
    r = subprocess.run([sys.executable, "-m", "nnhfc.cli", "compare", str(dist / SSP_NAME),
                        "--variant", "Nope", "--out", str(tmp_path)], capture_output=True, text=True)
    assert r.returncode == 1 and len(r.stderr.strip().splitlines()) == 1 and "no variant 'Nope'" in r.stderr
