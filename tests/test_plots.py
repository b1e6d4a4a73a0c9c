"""The plots people read (:mod:`experiments.plots`, :mod:`experiments.study_report`'s study plots):
tick labels as a person writes them, units and words on the axes, a few panels per
picture, and the run plot of ``nnhfc run --plot``."""

import math
import struct

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from cosim.results import Results  # noqa: E402
from experiments.plots import FIGURES, PARAMETERS, figure_label, parameter_label, plain_log_ticks, run_plot, sweep_plots  # noqa: E402
from experiments.study_report import KEY_FIGURES, SENSITIVITY_PANELS, study_plots, top_parameters  # noqa: E402
from experiments.study_spec import load_spec  # noqa: E402
from tests.conftest import ROOT  # noqa: E402


def png_size(path):
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n", f"{path.name} is not a PNG"
    return struct.unpack(">II", data[16:24])


def tick_texts(ax):
    ax.figure.canvas.draw()
    return [t.get_text() for axis in (ax.xaxis, ax.yaxis)
            for t in axis.get_majorticklabels() + axis.get_minorticklabels() if t.get_text()]


def test_log_ticks_read_as_plain_numbers():
    """A stability map over K_f = 1…20 and steps of 0.5…3 ms: less than two decades, where
    matplotlib labels the minor ticks "2×10⁰"; with plain_log_ticks they read 2, 5, 0.5."""
    fig, ax = plt.subplots()
    ax.loglog([1, 2, 5, 10, 20], [3.0, 2.0, 1.2, 0.8, 0.5], "o-")
    before = tick_texts(ax)
    assert any("times" in t or "×" in t for t in before), before   # what the issue saw
    plain_log_ticks(ax)
    after = tick_texts(ax)
    assert not any("times" in t or "×" in t or "^" in t for t in after), after
    assert {"1", "2", "5", "10", "20"} <= set(after) and "0.5" in after, after
    x = [t.get_text() for t in ax.xaxis.get_minorticklabels() if t.get_text()]
    assert "30" not in x and "3" not in x                 # 2 and 5 of each decade only
    plt.close(fig)
    fig, ax = plt.subplots()                              # less than a decade: 3 as well
    ax.loglog([1, 2, 5, 10], [3.0, 2.0, 1.0, 0.6], "o-")
    plain_log_ticks(ax)
    assert {"1", "2", "3"} <= set(tick_texts(ax)), tick_texts(ax)
    plt.close(fig)


def test_labels_name_the_figure_and_the_parameter_with_their_units():
    assert figure_label("max_abs_e") == "peak tracking error max|q1d - q1| (rad)"
    assert figure_label("rms_lambda_err") == "rms force error lambda_d - lambda_true (N)"
    assert parameter_label("plant.m[1]") == "tip mass, plant.m[1] (kg)"
    assert parameter_label("ctrl.Kf") == "force gain K_f, ctrl.Kf (-)"
    assert parameter_label("plant.unknown_thing") == "plant.unknown_thing"
    # every figure a study tabulates has words and a unit
    assert all(f in FIGURES and FIGURES[f][1] for f in KEY_FIGURES)
    # and every parameter the example study varies has a unit
    spec = load_spec(ROOT / "examples" / "study.toml")
    bases = {name.split(".", 1)[1].split("[")[0] for name in spec.varied}
    assert bases <= set(PARAMETERS), bases - set(PARAMETERS)


def test_top_parameters_ranks_by_mean_absolute_rho_over_the_steps():
    summary = {"per_step": [
        {"sensitivity": {"max_abs_e": [{"parameter": "a", "rho": 0.9}, {"parameter": "b", "rho": -0.5},
                                       {"parameter": "c", "rho": 0.1}]}},
        {"sensitivity": {"max_abs_e": [{"parameter": "b", "rho": -0.6}, {"parameter": "c", "rho": 0.2}]}},
    ]}
    # a: (0.9 + 0 [undefined at the 2nd step]) / 2 = 0.45; b: 0.55; c: 0.15
    ranked = top_parameters(summary, "max_abs_e", 2)
    assert [p for p, _ in ranked] == ["b", "a"]
    assert ranked[0][1] == [-0.5, -0.6]
    assert ranked[1][1][0] == 0.9 and math.isnan(ranked[1][1][1])
    assert top_parameters(summary, "rms_e", 3) == []


def _study(n_params=10, n_sets=12, steps=(1e-3, 2e-3)):
    """A summary and rows as :func:`experiments.study_report.summarize` gives them, with
    ``max_abs_e`` moved by parameter p0 most, then p1, then p2 (and a run not ok)."""
    rng = np.random.default_rng(0)
    params = [f"plant.m[{i + 1}]" for i in range(n_params)]
    rows = []
    for s in range(n_sets):
        x = rng.uniform(0.8, 1.2, n_params)
        for h in steps:
            rows.append({"h": h, "outcome": "unstable" if s == 0 else "ok",
                         **dict(zip(params, x)),
                         "max_abs_e": 3 * x[0] + 2 * x[1] + x[2], "rms_lambda_err": x[3], "max_abs_tau": x[4]})
    sens = [{"parameter": p, "rho": 0.9 - 0.05 * i} for i, p in enumerate(params)]
    per_step = [{"h": h, "sensitivity": {f: sens for f in ("max_abs_e", "rms_lambda_err", "max_abs_tau")}}
                for h in steps]
    summary = {"system": "test", "figures": ["max_abs_e", "rms_lambda_err", "max_abs_tau"],
               "parameters": params, "per_step": per_step, "spec": {"vary": {}}}
    return summary, rows


def test_sensitivity_has_a_few_panels_per_figure_not_one_per_parameter(tmp_path):
    """Ten varied parameters and three figures made one strip of 30 panels (2080×552 at
    the example's nine); now a row per figure of the SENSITIVITY_PANELS parameters that move
    it most: 3 × 3 panels of 4.2 × 3.3 inches at 90 dpi."""
    summary, rows = _study()
    images = study_plots(summary, rows, tmp_path)
    w, h = png_size(images["sensitivity"])
    assert SENSITIVITY_PANELS == 3
    assert (w, h) == (round(4.2 * 3 * 90), round(3.3 * 3 * 90))
    w, h = png_size(images["distributions"])
    assert (w, h) == (round(4.4 * 3 * 90), round(3.3 * 1 * 90))


def test_run_plot_draws_one_run_in_one_picture(tmp_path):
    t = np.linspace(0, 2, 2001)
    cols = {"e[1]": 0.1 * np.exp(-3 * t) * np.cos(5 * t), "lambda_true[1]": 10 - 3 * np.exp(-t),
            "lambda[1]": 10 - 3.1 * np.exp(-t), "lambda_d[1]": np.full_like(t, 10.0),
            "W_norm": 1 - np.exp(-t), "V_norm": 4.6 + 0 * t}
    res = Results(["time", *cols], np.column_stack([t, *cols.values()]))
    path = run_plot(res, tmp_path / "run.png", "a run")
    w, h = png_size(path)
    # 8 × 8.5 inches at 110 dpi (880 × 935), cropped to what is drawn, widened by the
    # legends beside the axes
    assert 800 <= w <= 1200 and 850 <= h <= 1000, (w, h)
    # without the sensor's λ and λ_d (an SSP whose controller records neither) it still draws
    less = Results(["time", "e[1]", "e[2]", "lambda_true[1]", "W_norm", "V_norm"],
                   np.column_stack([t, cols["e[1]"], -cols["e[1]"], cols["lambda_true[1]"],
                                    cols["W_norm"], cols["V_norm"]]))
    assert png_size(run_plot(less, tmp_path / "less.png")) [0] > 800


def test_stability_map_is_labelled_in_words_with_units(tmp_path):
    result = {"system": "test", "steps": [], "maps": []}
    maps = [{"parameter": "ctrl.Kf", "rows": [
        {"value": v, "observed_stable": h, "predicted": p}
        for v, h, p in ((1, 3e-3, 3.2e-3), (2, 2e-3, 2.1e-3), (5, 1e-3, 1.05e-3), (10, 5.5e-4, 5.7e-4))]}]
    images = sweep_plots(result, tmp_path, maps)
    print(images["map_ctrl_Kf"])
    w, h = png_size(images["map_ctrl_Kf"])
    # 7 × 5 inches at 110 dpi (770 × 550), cropped to what is drawn, the legend below
    assert 650 <= w <= 900 and 450 <= h <= 700, (w, h)


@pytest.mark.parametrize("name", ["sensitivity", "distributions"])
def test_the_committed_study_plots_are_readable_sizes(name):
    """docs/study's plots as regenerated (``python -m experiments.study_report examples/study.toml
    docs/study``): no side longer than 1600 px, none shorter than 600 (the old strip was
    2080 × 552)."""
    w, h = png_size(ROOT / "docs" / "study" / f"{name}.png")
    assert 600 <= min(w, h) and max(w, h) <= 1600, (w, h)


def test_the_run_plots_rows_are_every_strideth_and_bounded_whatever_the_length():
    """:class:`experiments.thinned.ThinnedRows` (what ``nnhfc run --plot`` draws): fed 10^6 points
    in blocks of uneven size, it holds at most 2 * limit + 1 rows, at least limit, and they
    are exactly the points k with k % stride == 0 and the last, of the columns drawn
    (prefixes dropped), the others left out."""
    from experiments.thinned import ThinnedRows
    n, limit = 1_000_003, 1000
    k = np.arange(n)
    names = ["time", "ctrl.e[1]", "plant.q[1]", "plant.lambda_true[1]", "ctrl.W_norm"]
    table = np.column_stack([k * 1e-3, np.sin(k * 1e-3), k * 2.0, np.cos(k * 1e-3), k * 0.5])
    thin = ThinnedRows(limit)
    thin.begin(names)
    rng = np.random.default_rng(5)
    first = 0
    while first < n:
        size = int(rng.integers(1, 40_000))
        thin.write(table[first:first + size], first)
        assert thin.kept <= 2 * limit
        first += size
    res = thin.results()
    assert res.names == ["time", "e[1]", "lambda_true[1]", "W_norm"]
    stride = thin.stride
    assert limit <= thin.kept <= 2 * limit and stride == 2 ** round(math.log2(stride))
    want = np.concatenate([k[k % stride == 0], [n - 1]] if (n - 1) % stride else [k[k % stride == 0]])
    np.testing.assert_array_equal(res.data, table[want][:, [0, 1, 3, 4]])
    # a short run keeps every point
    short = ThinnedRows(limit)
    short.begin(names)
    short.write(table[:500], 0)
    np.testing.assert_array_equal(short.results().data, table[:500][:, [0, 1, 3, 4]])
