"""nnhfc compare: what the NN buys over learning-off, and how close it gets to computed torque."""

import json
import struct
import subprocess
import sys

import numpy as np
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
    assert (f"The force error is about the same with and without learning ({nn['rms_lambda_err']:.3g} N "
            f"against {off['rms_lambda_err']:.3g} N)") in report
    assert f"Made by `nnhfc compare {dist / SSP_NAME} --out {out}`." in report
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


def _figs(e_nn, e_off, e_ct, f_nn, f_off, f_ct):
    return {"nn": {"max_abs_e": e_nn, "rms_lambda_err": f_nn},
            "learning_off": {"max_abs_e": e_off, "rms_lambda_err": f_off},
            "computed_torque": {"max_abs_e": e_ct, "rms_lambda_err": f_ct}}


@pytest.mark.parametrize("figs, says, never", [
    (_figs(3.45e-3, 0.1775, 3.2e-5, 3.371, 3.245, 1.04e-3),
     ["down by a factor of 51.4", "about the same with and without learning (3.37 N against 3.25 N)",
      "cancels all of f and leaves 0.00104 N", "reaches 3.2e-05 rad, below the NN's"], ["differs"]),
    (_figs(3.45e-3, 0.1775, 3.2e-5, 2.19, 3.61, 1.04e-3),
     ["The force error differs with learning: 2.19 N against 3.61 N with learning off (lower by a factor of 1.65)"],
     ["about the same", "tuned by L r alone"]),
    (_figs(0.2, 0.1, 0.3, 3.0, 3.0, 4.0),
     ["raises the peak tracking error by a factor of 2", "reaches 0.3 rad, above the NN's",
      "Computed torque leaves a force error of 4 N"], ["down by", "cancels all of f"]),
    (_figs(0.1, 0.11, 0.1, 3.0, 3.0, 3.0), ["leaves the peak tracking error about the same"], ["down by"]),
])
def test_the_reports_sentences_follow_its_figures(figs, says, never):
    """Each sentence is chosen and filled by the figures (a fixed one said 'nearly the
    same ... 2.19 N against 3.61 N'). Within a factor SAME = 1.2 is 'about the same'."""
    from experiments.compare import findings
    text = " ".join(findings(figs))
    for phrase in says:
        assert phrase in text, (phrase, text)
    for phrase in never:
        assert phrase not in text, (phrase, text)


@pytest.mark.slow
def test_a_short_comparison_reports_what_its_figures_show_and_its_exact_command(dist, tmp_path):
    """`nnhfc compare --stop 5`: the force errors of the NN and of learning off differ by
    more than 20 % (over 2.5-5 s the weights are still settling), and the report says so
    with its own figures, and carries the command that made it, --stop 5 included."""
    out = tmp_path / "short"
    cases, _ = run_compare(dist, out, "--stop", "5")
    nn, off = cases["nn"]["rms_lambda_err"], cases["learning_off"]["rms_lambda_err"]
    assert max(nn, off) > 1.2 * min(nn, off), (nn, off)
    report = (out / "report.md").read_text()
    assert f"The force error differs with learning: {nn:.3g} N against {off:.3g} N" in report
    assert "tuned by L r alone" not in report
    assert f"Made by `nnhfc compare {dist / SSP_NAME} --stop 5 --out {out}`." in report


@pytest.mark.slow
def test_learning_off_against_the_monolithic_reference(dist):
    """The comparison's figures held to the reference computed independently (one ODE, scipy,
    rtol 1e-9) for the same controllers, within bounds that follow from the trajectories:

    * ``|max|e|_cosim - max|e|_ref| <= max_t |q1_cosim - q1_ref|`` (e = q1d - q1, the triangle
      inequality), over the figures' window 10-20 s;
    * ``|rms λ̃_cosim - rms λ̃_ref| <= rms(λ_true,cosim - λ_true,ref)`` (Minkowski);
    * the ratio learning off / NN then lies in the interval those bounds give.

    The old test asked for a ratio >= 20 and force errors within 20 % of each other, where the
    figures are a ratio of 51.5 and 3.37 N against 3.25 N."""
    from experiments.reference import simulate_reference
    from experiments.runs import run_system
    from experiments.scenarios import make_scenario
    from experiments.summary import robot_view, summary

    bounds = {}
    for case, settings in (("nn", {}), ("learning_off", {"ctrl.learning": "false"})):
        cos, _ = run_system(dist / SSP_NAME, settings=dict(settings))
        cos = robot_view(cos)
        ref = simulate_reference(make_scenario("default", dict(settings)), output_interval=1e-3)
        assert np.array_equal(cos.time, ref.time) or np.allclose(cos.time, ref.time, rtol=0, atol=1e-12)
        w = cos.time >= 10.0 - 1e-9
        d_q1 = np.max(np.abs(cos["q[1]"][w] - ref["q[1]"][w]))
        d_lam = np.sqrt(np.mean((cos["lambda_true[1]"][w] - ref["lambda_true[1]"][w]) ** 2))
        fc, fr = summary(cos), summary(ref)
        assert abs(fc["max_abs_e"] - fr["max_abs_e"]) <= d_q1, (case, fc["max_abs_e"], fr["max_abs_e"], d_q1)
        assert abs(fc["rms_lambda_err"] - fr["rms_lambda_err"]) <= d_lam, case
        bounds[case] = (fc["max_abs_e"], fr["max_abs_e"], d_q1)
    (nn_c, nn_r, nn_d), (off_c, off_r, off_d) = bounds["nn"], bounds["learning_off"]
    lo, hi = (off_r - off_d) / (nn_r + nn_d), (off_r + off_d) / (nn_r - nn_d)
    assert lo <= off_c / nn_c <= hi, (lo, off_c / nn_c, hi)
    # the coupling error stays well below what it is compared with: the bounds are not vacuous
    assert nn_d < 0.5 * nn_r and off_d < 0.05 * off_r, (nn_d, nn_r, off_d, off_r)


@pytest.mark.slow
def test_sigterm_keeps_the_table_of_the_cases_done(dist, tmp_path):
    """SIGTERM to a 120 s compare once a case has finished: exit 143, one line saying
    "terminated" and which cases compare.csv keeps, its rows exactly those cases, each of
    whole figures (0 < rms e <= max|e| and rms tau <= max|tau|, exact for any run)."""
    import csv
    import re
    import signal

    from tests.test_sweep import signalled
    out = tmp_path / "cmp"
    code, lines, _ = signalled(["compare", str(dist / SSP_NAME), "--stop", "120", "--out", str(out)],
                                    lambda line: re.match(r"  compare: [12]/3 done", line), signal.SIGTERM)
    assert code == 143, lines
    m = re.fullmatch(rf"nnhfc: terminated: ([123]) of 3 cases done, kept in {re.escape(str(out / 'compare.csv'))}"
                     r"( \(.*\))?", lines[-1])
    assert m and [x for x in lines if x.startswith("nnhfc:")] == [lines[-1]], lines
    with open(out / "compare.csv", newline="") as fh:
        table = list(csv.DictReader(fh))
    assert len(table) == int(m.group(1))
    from experiments.compare import CASES
    assert {row["case"] for row in table} <= set(CASES)
    for row in table:
        f = {k: float(v) for k, v in row.items() if k != "case"}
        assert 0 < f["rms_e"] <= f["max_abs_e"] and 0 < f["rms_tau"] <= f["max_abs_tau"], row
