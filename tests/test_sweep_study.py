"""Study files: parsing, expansion and the named errors of bad files; the built-in metrics on frames whose
answers are known by hand. Pure and fast: no FMU is run (resolution is not part of the expansion)."""
from __future__ import annotations

import math
import tomllib

import numpy as np
import pandas as pd
import pytest

from orchestration.engine.errors import ConfigError
from orchestration.sweep import list_studies
from orchestration.sweep.metrics import (compute_metrics, direction_reversals, electrical_energy, failure_time,
                                         late_errors, metric_columns, metric_settings, peak_abs,
                                         sign_changes_per_second, TORQUE)
from orchestration.sweep.study import expand_study, load_study, parse_study

MINIMAL = """
scenario = "paper-regulation-1"
level = "kinematic"
stop_time = 2.0
[axes]
"kinematic.phi" = [0.0, 1.0]
"rate.kinematic" = [500, 1000]
"""


def _study(text: str):
    return parse_study(tomllib.loads(text))


def test_minimal_study_is_the_grid_of_four_runs():
    study = _study(MINIMAL)
    runs = expand_study(study)
    assert study.n_runs == 4 and len(runs) == 4
    assert [dict(r.values) for r in runs] == [
        {"kinematic.phi": 0.0, "rate.kinematic": 500}, {"kinematic.phi": 0.0, "rate.kinematic": 1000},
        {"kinematic.phi": 1.0, "rate.kinematic": 500}, {"kinematic.phi": 1.0, "rate.kinematic": 1000}]
    last = runs[-1].options
    assert last.level == "kinematic" and last.stop_time == 2.0 and last.scheme is None
    assert last.sets == (("kinematic", "phi", 1.0),) and dict(last.rates) == {"kinematic": 1000.0}
    assert runs[0].source == "paper-regulation-1"


def test_ranges_samples_zip_and_special_axes():
    study = _study("""
scenario = "paper-regulation-1"
coupling = "jacobi"
[set]
"kinematic.k1" = 0.7
[rates]
plant = 2000
[axes]
"kinematic.phi" = {start = -3.0, stop = 3.0, num = 4, endpoint = false}
coupling = ["gauss-seidel", "jacobi"]
level = ["kinematic", "motor"]
[zip.gains]
"kinematic.alpha1" = {distribution = "uniform", low = 0.2, high = 0.6, n = 3, seed = 7}
"kinematic.delta_d0" = [1.0, 2.0, 3.0]
""")
    assert [ax.name for ax in study.axes] == ["kinematic.phi", "coupling", "level", "kinematic.alpha1",
                                              "kinematic.delta_d0"]
    np.testing.assert_allclose(study.axes[0].values, [-3.0, -1.5, 0.0, 1.5])
    alphas = study.axes[3].values
    assert alphas == tuple(np.random.default_rng(7).uniform(0.2, 0.6, 3)) and all(0.2 <= a < 0.6 for a in alphas)
    assert _study(MINIMAL.replace("[0.0, 1.0]", "{distribution = \"uniform\", low = 0.0, high = 1.0, n = 2, "
                                  "seed = 7}")).axes[0].values == parse_study(tomllib.loads(MINIMAL.replace(
                                      "[0.0, 1.0]", "{distribution = \"uniform\", low = 0.0, high = 1.0, n = 2, "
                                      "seed = 7}"))).axes[0].values   # same seed, same sample
    runs = expand_study(study)
    assert len(runs) == 4 * 2 * 2 * 3 == study.n_runs
    r = runs[1]     # phi -3, gauss-seidel, kinematic, second zip entry
    assert r.values["coupling"] == "gauss-seidel" and r.options.scheme == "gauss_seidel"
    assert r.values["kinematic.delta_d0"] == 2.0 and r.values["kinematic.alpha1"] == alphas[1]
    assert dict(r.options.rates) == {"plant": 2000.0}
    assert ("kinematic", "k1", 0.7) in r.options.sets and ("kinematic", "alpha1", alphas[1]) in r.options.sets
    assert runs[-1].options.level == "motor" and runs[-1].options.scheme == "jacobi"


def test_scenario_axis_and_integers_sample():
    study = _study("""
[axes]
scenario = ["paper-regulation-1", "paper-regulation-2"]
"rate.plant" = {distribution = "integers", low = 1000, high = 1002, n = 2, seed = 1}
""")
    runs = expand_study(study)
    assert [r.source for r in runs] == ["paper-regulation-1"] * 2 + ["paper-regulation-2"] * 2
    assert all(isinstance(v, int) and 1000 <= v <= 1002 for v in study.axes[1].values)


@pytest.mark.parametrize("text, needle", [
    ("", "empty study"),
    ('scenario = "paper-regulation-1"\n', "no axes"),
    ('[axes]\n"kinematic.phi" = [0.0]\n', "no scenario"),
    (MINIMAL.replace('"rate.kinematic"', '"gain"'), "unknown axis 'gain'"),
    (MINIMAL.replace("[500, 1000]", "[]"), "no values"),
    (MINIMAL.replace("[500, 1000]", '["fast"]'), "finite number"),
    (MINIMAL.replace("[500, 1000]", "[-5]"), "must be > 0"),
    (MINIMAL.replace("[500, 1000]", "500"), "expected a list of values"),
    (MINIMAL.replace("[500, 1000]", "{start = 1, stop = 2}"), "a range takes the keys start, stop, num"),
    (MINIMAL.replace("[500, 1000]", "{distribution = \"beta\", low = 1, high = 2, n = 2, seed = 0}"),
     "distribution 'beta' unknown"),
    (MINIMAL.replace("[500, 1000]", "{distribution = \"uniform\", low = 1, high = 2, n = 2}"), "exactly the keys"),
    (MINIMAL.replace('level = "kinematic"', 'level = "quantum"'), "level 'quantum' unknown"),
    (MINIMAL + 'coupling = ["gauss", "jacobi"]\n', "coupling 'gauss' unknown"),
    (MINIMAL.replace("stop_time = 2.0", "stop_time = -1.0"), "stop_time must be > 0"),
    (MINIMAL.replace("stop_time = 2.0", "stoptime = 2.0"), "unknown key(s) stoptime"),
    (MINIMAL + '[zip.g]\n"kinematic.k1" = [1, 2]\n"kinematic.k2" = [1]\n', "need one length"),
    (MINIMAL + '[zip.g]\n"kinematic.phi" = [1, 2]\n', "given twice"),
    (MINIMAL + "[metrics]\nnames = [\"speed\"]\n", "unknown metric(s) speed"),
    (MINIMAL + "[metrics]\nsettle_time = \"late\"\n", "settle_time must be a number"),
    (MINIMAL + "[metrics]\nbounds = \"tight\"\n", "bounds must be \"paper\""),
    (MINIMAL + "[[figures.paths]]\naxis = \"plant.mu\"\n", "axis must be one of the study's axes"),
    (MINIMAL + "[[figures.metric]]\nmetric = \"late_X_err\"\naxes = []\n", "one or two"),
])
def test_bad_study_files_are_named_errors(text, needle):
    with pytest.raises(ConfigError) as err:
        _study(text)
    assert needle in str(err.value)


RUN_LIST = """
stop_time = 2.0
[axes]
coupling = ["gauss-seidel", "jacobi"]
[[runs]]
scenario = "paper-tracking-2"
level = "kinematic"
label = "common x0.5"
"rate.reference" = 56.0
"rate.kinematic" = 56.0
"rate.plant" = 56.0
output_interval = 0.125
[[runs]]
scenario = "paper-regulation-1"
level = "motor"
label = "motor x2"
"rate.motor" = 2000.0
stop_time = 1.5
"""


def test_run_list_is_one_factor_and_omitted_axes_keep_the_defaults():
    study = _study(RUN_LIST)
    runs = expand_study(study)
    assert study.n_runs == len(runs) == 4
    assert [ax.name for ax in study.axes] == ["coupling", "scenario", "level", "label", "rate.reference",
                                              "rate.kinematic", "rate.plant", "output_interval", "rate.motor",
                                              "stop_time"]
    first, last = runs[0], runs[3]
    assert first.source == "paper-tracking-2" and first.options.level == "kinematic"
    assert dict(first.options.rates) == {"reference": 56.0, "kinematic": 56.0, "plant": 56.0}
    assert first.options.output_interval == 0.125 and first.options.scheme == "gauss_seidel"
    assert last.source == "paper-regulation-1" and last.options.level == "motor" and last.options.scheme == "jacobi"
    assert dict(last.options.rates) == {"motor": 2000.0}        # the others at the level's default
    assert last.options.output_interval is None and last.options.stop_time == 1.5
    assert first.options.stop_time == 2.0
    assert last.values["rate.plant"] is None and last.values["label"] == "motor x2"
    assert all(dict(r.options.sets) == {} for r in runs)        # a label changes nothing of the run


@pytest.mark.parametrize("text, needle", [
    (RUN_LIST.replace('"rate.motor" = 2000.0', '"rate.motor" = -5.0'), "a rate in Hz must be > 0"),
    (RUN_LIST.replace('label = "motor x2"', "label = 2"), "a label is a string"),
    (RUN_LIST.replace("output_interval = 0.125", "output_interval = 0"), "output interval in s must be > 0"),
    (RUN_LIST.replace("stop_time = 1.5", "stop_time = -1.0"), "a stop time in s must be > 0"),
    (RUN_LIST.replace('scenario = "paper-regulation-1"\n', ""), "gives no scenario"),
    (RUN_LIST.replace('coupling = ["gauss-seidel", "jacobi"]', '"rate.motor" = [1000.0]'), "given twice"),
    ("runs = []\n" + RUN_LIST.split("[[runs]]")[0], "non-empty array of non-empty tables"),
    (RUN_LIST.replace('"rate.motor"', '"motor"'), "[[runs]] #2: unknown axis 'motor'"),
])
def test_bad_run_lists_are_named_errors(text, needle):
    with pytest.raises(ConfigError) as err:
        _study(text)
    assert needle in str(err.value)


def test_load_study_names_the_file(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("scenario = \n")
    with pytest.raises(ConfigError, match="bad.toml: TOML syntax error"):
        load_study(bad)
    with pytest.raises(ConfigError, match="unknown study 'nope'; shipped studies"):
        load_study("nope")


def test_shipped_studies_parse():
    assert list_studies() == ["paper-fig11", "regulation-1-tuning"]    # the validation's are not the user's
    for name in list_studies():
        study = load_study(name)
        assert study.n_runs == len(expand_study(study)) > 0


# ---------------------------------------------------------------------------------------------------------------
# metrics on hand-made frames

def _frame(**cols):
    return pd.DataFrame({"time": np.arange(len(next(iter(cols.values())))) * 0.5, **cols})


def test_late_errors_and_bounds():
    f = _frame(**{"kinematic.X_err": [1.0, -0.5, 0.002, -0.003], "kinematic.Y_err": [1.0, 0.0, 0.0, 1e-4],
                  "kinematic.theta_err": [0.3, 0.2, -0.005, 0.001]})
    # rows at t = 0, 0.5, 1.0, 1.5; late = t > 0.5
    assert late_errors(f, 0.5) == {"X_err": 0.003, "Y_err": 1e-4, "theta_err": 0.005}
    assert all(math.isnan(v) for v in late_errors(f, 2.0).values())
    settings = metric_settings({"names": ["late_error"], "bounds": {"X_err": 0.004, "Y_err": 1e-3}})
    assert metric_columns(settings) == ("late_X_err", "late_Y_err", "late_theta_err", "meets_bounds")
    ok = compute_metrics(f, settings, settle_time=0.5, completed=True, bounds={"X_err": 0.004, "Y_err": 1e-3})
    assert ok["meets_bounds"] is True and ok["late_X_err"] == 0.003
    tight = compute_metrics(f, settings, settle_time=0.5, completed=True, bounds={"X_err": 0.003})
    assert tight["meets_bounds"] is False       # strict, as the paper's "<"
    failed = compute_metrics(f, settings, settle_time=0.5, completed=False, bounds={"X_err": 1.0})
    assert failed["meets_bounds"] is False


def test_failure_time_failure_divergence_and_none():
    f = _frame(**{"kinematic.X_err": [0.0, 3.0, 4.0, 0.0], "kinematic.Y_err": [1.0, 4.0, 0.0, 0.0]})
    assert failure_time(f, completed=False, failed_at=0.75, divergence=5.0) == 0.75
    assert failure_time(f, completed=False, failed_at=None, divergence=5.0) == 1.5
    assert failure_time(f, completed=True, failed_at=None, divergence=4.5) == 0.5   # hypot(3, 4) = 5
    assert math.isnan(failure_time(f, completed=True, failed_at=None, divergence=5.0))


def test_peaks_reversals_chatter_energy():
    f = _frame(**{"dynamic.tau_L": [0.1, -0.25, 0.25, -0.25, 0.0], "dynamic.tau_R": [0.0, 0.1, 0.2, 0.1, 0.1],
                  "plant.v_x": [0.0, 0.2, 0.0005, -0.1, 0.3]})
    assert peak_abs(f, TORQUE) == 0.25
    assert direction_reversals(f["plant.v_x"].to_numpy(), 1e-3) == 2    # + (band) - +
    assert direction_reversals(np.array([0.0005, -0.0005, 0.0]), 1e-3) == 0
    # tau_L signs + - + - (0 skipped): 3 changes; tau_R: none; over 2 s: mean (3 + 0) / 2 / 2
    assert sign_changes_per_second(f, TORQUE) == 0.75
    motor = _frame(**{"drive.u_L_applied": [1.0, 1.0, 1.0], "drive.u_R_applied": [2.0, 2.0, 0.0],
                      "drive.i_L": [0.0, 1.0, 1.0], "drive.i_R": [1.0, 1.0, 1.0]})
    # power L: 0, 1, 1 -> 0.25 + 0.5; power R: 2, 2, 0 -> 1.0 + 0.5 (dt = 0.5)
    assert electrical_energy(motor) == pytest.approx(2.25, rel=0, abs=1e-15)
    assert math.isnan(electrical_energy(f)) and math.isnan(peak_abs(f, (("drive.i_L", "drive.i_R"),)))
    row = compute_metrics(f, metric_settings({}), settle_time=0.5, completed=True)
    assert row["peak_tau"] == 0.25 and row["reversals"] == 2 and row["chatter_hz"] == 0.75
    assert math.isnan(row["peak_u"]) and math.isnan(row["energy_J"]) and math.isnan(row["late_X_err"])


def test_paths_figure_views_the_completed_runs():
    """A failed run's path to NaN (here 1 km away) must not shrink the completed runs to a dot: the view is
    theirs; empty axis values stay out of the legend."""
    import numpy as np
    from orchestration.plots import new_figure
    from orchestration.sweep.figures import _paths
    t = np.linspace(0.0, 1.0, 50)
    ok = {"plant.X": np.cos(t), "plant.Y": np.sin(t)}
    bad = {"plant.X": 1000.0 * t, "plant.Y": -1000.0 * t}
    fig, ax = new_figure(squeeze=True)
    _paths(ax, [({"status": "ok", "label": "a", "rate.plant": ""}, ok),
                ({"status": "nan", "label": "b", "rate.plant": "125"}, bad)], ["label", "rate.plant"])
    x0, x1 = ax.get_xlim()
    assert -0.5 < x0 < 0.1 and 0.9 < x1 < 1.5
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert labels[0] == "label = a" and labels[1] == "label = b, rate.plant = 125 (nan)"


def test_paths_figure_draws_what_the_runs_aim_at():
    """Tracking: the reference path of the rows' scenario over the runs' time, checked against (153)-(154)
    written out here (rho = 1 + 0.2 sin(0.9 t), a = 0.15: X_r = rho cos(a t) - 1, Y_r = rho sin(a t)), and no
    "goal q_r" at the origin (it was drawn for every scenario); regulation: the goal q_r = 0."""
    import numpy as np
    from orchestration.plots import new_figure
    from orchestration.sweep.figures import _paths
    t = np.linspace(0.0, 40.0, 200)
    trace = {"time": t, "plant.X": 0.01 * t, "plant.Y": 0.0 * t}
    fig, ax = new_figure(squeeze=True)
    _paths(ax, [({"status": "ok", "label": "a", "scenario": "paper-tracking-2"}, trace)], ["label"])
    labels = [x.get_text() for x in ax.get_legend().get_texts()]
    assert labels == ["label = a", "reference path (paper-tracking-2)"]
    line = next(ln for ln in ax.get_lines() if ln.get_label() == "reference path (paper-tracking-2)")
    x, y = line.get_xdata(), line.get_ydata()
    tt = np.linspace(0.0, 40.0, len(x))
    rho = 1.0 + 0.2 * np.sin(0.9 * tt)
    np.testing.assert_allclose(x, rho * np.cos(0.15 * tt) - 1.0, atol=1e-12)
    np.testing.assert_allclose(y, rho * np.sin(0.15 * tt), atol=1e-12)
    fig, ax = new_figure(squeeze=True)
    _paths(ax, [({"status": "ok", "label": "a", "scenario": "paper-regulation-1"}, trace)], ["label"])
    assert [x.get_text() for x in ax.get_legend().get_texts()] == ["label = a", "goal q_r"]
