"""orchestration.validation: the outcome classes on hand-made frames whose class is known, the generator of the
grid study on made-up boundaries, the confusion matrix, the predictions joined by hash; the studies and their
records in results/validation (kept byte for byte, regenerated from their seeds, out of the wheel) and the
tools' command lines. Pure and fast but for the draw from the seeds (it reads the built FMUs' defaults)."""
from __future__ import annotations

import math
import tomllib

import numpy as np
import pandas as pd
import pytest

from orchestration.engine.errors import ConfigError
from orchestration.sweep.metrics import RunView, compute_metrics, metric_columns, metric_settings
from orchestration.sweep.study import expand_study, load_study, parse_study
from orchestration.validation import METRICS, VALIDATION_DIR, list_studies, study_path
from orchestration.validation.outcome import alternation_share, classify_outcome, late_ratio, limit_chatter
from orchestration.validation.rate_grid import (MULTIPLIERS, estimate, estimate_seconds, grid_runs,
                                                output_interval, round_rate, study_toml)

BOUNDS = {"X_err": 1e-3, "Y_err": 1e-3, "theta_err": 0.01}
LIMITS = {"drive.u_max": 12.0, "dynamic.tau_max": 0.25}


def _frame(dt: float = 1e-3, stop: float = 10.0, *, err: float = 1e-4, level: str = "motor", u=None):
    """Errors `err` (m and rad), and the level's actuation `u(t)` (voltage, torque or the two commands)."""
    t = np.arange(round(stop / dt) + 1) * dt
    cols = {"time": t, "kinematic.X_err": np.full_like(t, err), "kinematic.Y_err": np.full_like(t, -err),
            "kinematic.theta_err": np.full_like(t, err)}
    sig = u(t) if u is not None else np.zeros_like(t)
    names = {"motor": ("drive.u_L_applied", "drive.u_R_applied"), "dynamic": ("dynamic.tau_L", "dynamic.tau_R"),
             "kinematic": ("kinematic.v_d", "kinematic.omega_d")}[level]
    cols.update({names[0]: sig, names[1]: sig})
    return pd.DataFrame(cols)


def _chatter(limit):
    """Bang-bang at the limit, sign every 1-2 rows (as the motor level locked into chatter)."""
    return lambda t: limit * np.where((np.arange(t.size) // 2 + np.arange(t.size) // 3) % 2, 1.0, -1.0)


def _classify(frame, completed=True, settle=5.0):
    return classify_outcome(frame, completed=completed, settle_time=settle, bounds=BOUNDS, limits=LIMITS)


def test_diverged_failed_nan_or_late_error_over_ten_bounds():
    assert _classify(_frame(), completed=False)["outcome"] == "diverged"
    nan = _frame()
    nan.loc[100, "kinematic.Y_err"] = math.nan                  # before the settle time: still diverged
    assert _classify(nan)["outcome"] == "diverged" and _classify(nan)["late_bound_ratio"] == math.inf
    assert _classify(_frame(err=0.0101))["outcome"] == "diverged"      # theta~ 0.0101 < 10 x 0.01, X~ 10.1 x 1 mm
    out = _classify(_frame(err=0.0099))
    assert out["outcome"] == "settled" and out["late_bound_ratio"] == pytest.approx(9.9)
    early = _frame()
    early.loc[early.time < 5.0, "kinematic.X_err"] = 3.0        # large before the settle time only
    assert _classify(early)["outcome"] == "settled"


@pytest.mark.parametrize("level, limit", [("motor", 12.0), ("dynamic", 0.25)])
def test_chatter_at_the_limit_is_locked_the_standstill_cycle_is_not(level, limit):
    locked = _classify(_frame(level=level, u=_chatter(limit)))
    assert locked["outcome"] == "chatter-locked"
    assert locked["late_limit_share"] == 1.0 and locked["late_sign_hz"] > 300
    # docs/analysis.md 2.4: a 5.1 Hz oscillation at 4.5 % of the limit after settling
    cycle = _classify(_frame(level=level, u=lambda t: 0.045 * limit * np.sin(2 * np.pi * 5.1 * t)))
    assert cycle["outcome"] == "settled" and cycle["late_limit_share"] == 0.0
    assert cycle["late_sign_hz"] == pytest.approx(10.2, abs=0.3)
    # at the limit but slow (a long saturated push), or fast but inside the limit: not locked
    slow = _classify(_frame(level=level, u=lambda t: limit * np.sign(np.sin(2 * np.pi * 2.0 * t + 0.1))))
    assert slow["outcome"] == "settled" and slow["late_limit_share"] == 1.0
    inside = _classify(_frame(level=level, u=lambda t: 0.4 * _chatter(limit)(t)))
    assert inside["outcome"] == "settled" and inside["late_sign_hz"] > 300
    # the dynamic level's paper-tracking-1 at 625 Hz: a sign change every row at 80 % RMS, 35 % at the limit
    row = _classify(_frame(level=level, u=lambda t: limit * np.where(np.arange(t.size) % 3 == 0, 1.0, 0.7)
                           * (-1.0) ** np.arange(t.size)))
    assert row["outcome"] == "chatter-locked" and row["late_limit_share"] == pytest.approx(1 / 3, abs=0.01)
    # only the last 5 s count: chatter that dies out at 4 s is not locked
    dies = _classify(_frame(level=level, u=lambda t: np.where(t < 4.0, _chatter(limit)(t), 0.0)))
    assert dies["outcome"] == "settled"
    # a locked run whose errors are over 10 x the bounds is diverged (the first rule), its numbers still given
    both = _classify(_frame(level=level, u=_chatter(limit), err=1.0))
    assert both["outcome"] == "diverged" and both["late_limit_share"] == 1.0


def test_kinematic_commands_alternating_are_locked_smooth_ones_not():
    alt = _frame(dt=0.02, level="kinematic", u=lambda t: 0.2 + 0.05 * (-1.0) ** np.arange(t.size))
    assert alternation_share(alt, ("kinematic.v_d",), 5.0, 1e-3) == 1.0
    assert _classify(alt)["outcome"] == "chatter-locked"
    period6 = _frame(dt=1 / 30, level="kinematic", u=lambda t: 0.1 * np.sin(2 * np.pi * np.arange(t.size) / 6 + 0.3))
    assert _classify(period6)["late_alternation"] == pytest.approx(1 / 3, abs=0.02)
    assert _classify(period6)["outcome"] == "chatter-locked"
    smooth = _frame(dt=0.02, level="kinematic", u=lambda t: 0.2 * np.sin(0.2 * t))
    assert _classify(smooth)["late_alternation"] == 0.0 and _classify(smooth)["outcome"] == "settled"
    tiny = _frame(dt=0.02, level="kinematic", u=lambda t: 1e-4 * (-1.0) ** np.arange(t.size))   # inside the band
    assert _classify(tiny)["outcome"] == "settled"


def test_limit_chatter_and_late_ratio_by_hand():
    f = pd.DataFrame({"time": [0.0, 1.0, 2.0, 3.0, 4.0], "a": [12.0, -12.0, 12.0, 1.0, -11.9],
                      "b": [0.0, 0.0, 0.0, 0.0, 0.0]})
    share, rms, rate = limit_chatter(f, ("a", "b"), 12.0, 10.0, 0.99)
    assert share == pytest.approx((4 / 5 + 0) / 2) and rate == pytest.approx((3 / 4 + 0) / 2)
    assert rms == pytest.approx(np.sqrt((3 * 144 + 1 + 11.9 ** 2) / 5) / 12 / 2)
    g = pd.DataFrame({"time": [0.0, 1.0, 2.0], "kinematic.X_err": [5.0, 0.002, -0.004]})
    assert late_ratio(g, 0.5, BOUNDS) == pytest.approx(4.0)
    assert math.isnan(late_ratio(g.drop(columns="kinematic.X_err"), 0.5, BOUNDS))


def test_outcome_metric_columns_and_needs_bounds(monkeypatch):
    """The validation's outcome metric through the sweep's hook: its columns, computed on the worker from the
    run's frame and its system's limits; a study asking for it needs bounds; a study without the hook does not
    know it; never a default."""
    from orchestration.validation import outcome
    settings = metric_settings({"names": ["outcome"], "bounds": "paper"}, metrics=METRICS)
    assert metric_columns(settings) == ("outcome", "late_bound_ratio", "late_limit_share", "late_rms_ratio",
                                        "late_sign_hz", "late_alternation")
    seen = []
    monkeypatch.setattr(outcome, "actuation_limits", lambda system: seen.append(system) or LIMITS)
    out = compute_metrics(_frame(u=_chatter(12.0)), settings, settle_time=5.0, completed=True, bounds=BOUNDS,
                          system="the system")
    assert out["outcome"] == "chatter-locked" and seen == ["the system"]
    assert outcome.outcome_of_run(RunView(_frame(u=_chatter(12.0)), "s", True, 5.0, BOUNDS)) == out
    with pytest.raises(ConfigError, match="the outcome metric needs bounds"):
        metric_settings({"names": ["outcome"]}, metrics=METRICS)
    with pytest.raises(ConfigError, match="unknown metric.s. outcome; known here: late_error"):
        metric_settings({"names": ["outcome"], "bounds": "paper"})
    assert "outcome" not in metric_settings({}, metrics=METRICS).names   # not a default


# ---------------------------------------------------------------------------------------------------------------
# the study's generator

def test_round_rate_rules():
    assert round_rate(0.8 * 3805, ()) == 320                    # common: the nearest divisor of 40 s (3125 Hz)
    assert round_rate(3044, (1000, 1000, 200), "microsecond") == 329
    assert round_rate(3044, (1000, 1000, 200)) == 400           # 2500 Hz: a divisor of 200 us or a multiple
    assert round_rate(625, (1000,) * 5) == 2000                 # 500 Hz beside 1 kHz (1.6 ms -> 2 ms)
    assert round_rate(41.5, (1000,) * 5) == 24000               # 41.67 Hz = 1 kHz / 24
    assert round_rate(7000, (1000, 1000, 200)) == 200 and round_rate(9000, (1000, 1000, 200)) == 100
    with pytest.raises(ValueError, match="expected one of 'smallest-step', 'microsecond'"):
        round_rate(100, (1000,), "gcd")


def test_output_interval_odd_steps_at_most_2_khz():
    assert output_interval(1000) == 0.001 and output_interval(500) == 0.0005
    assert output_interval(200) == pytest.approx(0.0006)        # 3 steps of 5 kHz, not 2 (even)
    assert output_interval(329) == pytest.approx(0.000987)


BOUNDARIES = {
    "kinematic/paper-tracking-2/jacobi": {
        "defaults_us": {"reference": 1000, "kinematic": 1000, "plant": 1000},
        "common": 140.0, "instances": {"reference": 20.0, "kinematic": 167.0, "plant": 1500.0}},
    "kinematic/paper-tracking-2/gauss-seidel": {
        "defaults_us": {"reference": 1000, "kinematic": 1000, "plant": 1000},
        "common": 112.0, "instances": {"reference": 20.0, "kinematic": 120.0, "plant": 1e5}},
}


def test_grid_runs_and_study_file():
    runs, notes = grid_runs(BOUNDARIES)
    assert [r["coupling"] for r in runs[:4]] == ["gauss-seidel", "jacobi"] * 2        # interleaved groups
    assert all(r["label"].startswith("common") for r in runs[:10])
    assert any("reference: no boundary" in n for n in notes) and any("plant: no rate up to 100000 Hz predicted stable (this instance alone" in n for n in notes)
    jac = [r for r in runs if r["coupling"] == "jacobi"]
    common = [r for r in jac if r["label"].startswith("common")]
    assert [r["rate.kinematic"] for r in common] == [1e6 / round_rate(m * 140.0, ()) for m in MULTIPLIERS]
    assert all(r["rate.plant"] == r["rate.reference"] == r["rate.kinematic"] for r in common)
    plant = [r for r in jac if "rate.plant" in r and not r["label"].startswith("common")]
    assert all(set(r) == {"scenario", "level", "coupling", "label", "rate.plant", "output_interval"} for r in plant)
    # plant x1.25 (1875 Hz) and x2 (3000 Hz) round to 2 kHz and 4 kHz; x0.5 and x0.8 (750, 1200 Hz) to 1 kHz:
    # the default, i.e. no rate.plant at all, merged into one run with every multiplier in the label
    default = [r for r in jac if "plant x0.5" in r["label"]]
    assert len(default) == 1 and "plant x0.8" in default[0]["label"] and "rate.plant" not in default[0]
    defaults = BOUNDARIES["kinematic/paper-tracking-2/jacobi"]["defaults_us"]
    assert estimate_seconds({"rate.plant": 4000.0}, defaults) == pytest.approx(1.3 + 38e-6 * 40 * 6000)
    assert estimate(runs, BOUNDARIES)["total"] == pytest.approx(
        sum(estimate_seconds(r, defaults) for r in runs))
    text = study_toml(runs, notes, "smallest-step", estimate(runs, BOUNDARIES), "quasi-steady")
    assert "--rule smallest-step --method quasi-steady" in text and "quasi_steady_boundary" in text
    study = parse_study(tomllib.loads(text), metrics=METRICS)
    expanded = expand_study(study)
    assert len(expanded) == len(runs) and study.metrics.names[-2:] == ("outcome", "verdict")
    assert all(r.options.stop_time == 40.0 for r in expanded) and expanded[0].options.level == "kinematic"
    kin = [r for r in expanded if r.values.get("rate.kinematic") is not None and r.values.get("rate.plant") is None]
    assert all(r.options.output_interval == output_interval(round(1e6 / r.values["rate.kinematic"])) for r in kin)


def test_held_out_grid_other_multipliers_and_axes():
    """The held-out study (`rate-holdout.toml`): the same boundaries at 0.65 and 1.6 x, on the common-rate and
    kinematic axes only, named as given; the shipped study file parses with its own name and options."""
    from orchestration.validation.rate_grid import main as grid_main
    runs, _ = grid_runs(BOUNDARIES, "smallest-step", (0.65, 1.6), ("common", "kinematic"))
    assert runs and all(r["label"].split(" x")[0] in ("common", "kinematic") for r in runs)
    assert {r["label"].split(" x")[1].split(" ")[0] for r in runs} == {"0.65", "1.6"}
    text = study_toml(runs, [], "smallest-step", None, "quasi-steady", "rate-holdout", (0.65, 1.6),
                      ("common", "kinematic"))
    assert "--name rate-holdout --multipliers 0.65,1.6 --axes common,kinematic" in text
    assert parse_study(tomllib.loads(text), metrics=METRICS).name == "rate-holdout"
    shipped = load_study(VALIDATION_DIR / "rate-holdout.toml", METRICS)
    assert shipped.name == "rate-holdout" and shipped.metrics.bounds == "reachable" and shipped.n_runs == 88
    with pytest.raises(SystemExit):
        grid_main(["--multipliers", "0.5,x", "--out", "/nonexistent/x.toml"])


# ---------------------------------------------------------------------------------------------------------------
# the confusion matrix

def test_confusion_matrix_misses_and_done_when(tmp_path):
    from orchestration.validation.confusion import confusion, main, misses, report
    rows = [("kinematic", "stable", "settled")] * 5 + [("kinematic", "unstable", "diverged")] * 9 + [
        ("kinematic", "unstable", "settled"), ("motor", "stable", "diverged"), ("motor", "unstable", "chatter-locked"),
        ("motor", "", "settled"), ("motor", "stable", "")]
    df = pd.DataFrame(rows, columns=["level", "predicted", "outcome"])
    df["scenario"], df["label"], df["rate.kinematic"] = "paper-tracking-2", "common x1", "100.0"
    conf = confusion(df)
    assert conf.matrices["kinematic"].loc["unstable"].tolist() == [9, 0, 1]
    assert conf.matrices["motor"].loc["stable"].tolist() == [1, 0, 0]
    assert conf.total.to_numpy().sum() == 17 and conf.unchecked == 1 and conf.unfinished == 1
    assert conf.stable_diverged == 1 and conf.unstable_settled_share == pytest.approx(1 / 11) and not conf.done
    wrong = misses(df)
    assert sorted(zip(wrong["level"], wrong["predicted"], wrong["outcome"])) == [
        ("kinematic", "unstable", "settled"), ("motor", "stable", "diverged")]
    assert "rate.kinematic" in wrong.columns and "Misses (2)" in report(df)
    path = tmp_path / "runs.csv"
    df[df["level"] == "kinematic"].to_csv(path, index=False)
    assert main([str(tmp_path)]) == 0                 # 0 stable diverged, 1 of 10 unstable settled: accepted
    assert main([str(tmp_path / "none.csv")]) == 2
    text = report(df)
    assert "(accepted: 0)" in text and "accepted: no" in text and "issue" not in text


def test_common_steps_divide_the_span():
    runs, _ = grid_runs(BOUNDARIES)
    common = [r for r in runs if r["label"].startswith("common")]
    assert len(common) == 10 and all("stop_time" not in r for r in runs)
    for run in common:
        step_us = round(1e6 / run["rate.kinematic"])
        assert 40_000_000 % step_us == 0 and 1e6 / run["rate.kinematic"] == pytest.approx(step_us, abs=1e-9)
        target = float(run["label"].split(" of ")[1].split()[0]) * float(run["label"].split()[1][1:])
        assert abs(math.log(run["rate.kinematic"] / target)) < math.log(1.125)


def test_quasi_steady_boundary_bisects_over_runnable_rates():
    """With a stand-in test that passes from 300 Hz of the instance up: the common boundary is 300 Hz to 1 %,
    one instance's is the slowest runnable rate above it beside 1 kHz (1 kHz / 3)."""
    import types
    from orchestration.validation.rate_grid import quasi_steady_boundary
    watched = {"name": "kinematic"}

    def passes(rates):
        return rates[watched["name"]] >= 300.0
    inst = [types.SimpleNamespace(name=n, step=1e-3) for n in ("reference", "kinematic", "plant")]
    system = types.SimpleNamespace(instances=inst, scheme="jacobi")
    assert quasi_steady_boundary(system, None, passes) == pytest.approx(300.0, rel=0.011)
    assert quasi_steady_boundary(system, None, passes) >= 300.0
    assert quasi_steady_boundary(system, ["kinematic"], passes) == pytest.approx(1000.0 / 3)
    watched["name"] = "plant"
    assert quasi_steady_boundary(system, ["reference"], passes) == 20.0          # no effect: the lower end
    assert math.isnan(quasi_steady_boundary(system, ["plant"], passes, hi=250.0))


def test_quasi_steady_boundary_of_one_instance_searches_beside_its_default():
    """Stable only between 200 Hz and the default 1 kHz (as one motor-level instance made faster than the
    others): the boundary is found below the default (200 Hz = 1 kHz / 5), not given up because 100 kHz fails;
    stable only above 2 kHz: found above it."""
    import types
    from orchestration.validation.rate_grid import quasi_steady_boundary
    window = {"lo": 200.0, "hi": 1000.0}

    def passes(rates):
        return window["lo"] <= rates["drive"] <= window["hi"] * (1 + 1e-9)
    inst = [types.SimpleNamespace(name=n, step=1e-3) for n in ("motor", "drive", "plant")]
    system = types.SimpleNamespace(instances=inst, scheme="gauss_seidel")
    assert quasi_steady_boundary(system, ["drive"], passes) == pytest.approx(200.0)
    window.update(lo=2000.0, hi=1e9)
    assert quasi_steady_boundary(system, ["drive"], passes) == pytest.approx(2000.0)


def test_confusion_markdown_escapes_bars():
    from orchestration.validation.confusion import report
    df = pd.DataFrame({"level": ["kinematic"], "predicted": ["unstable"], "outcome": ["settled"],
                       "predicted_mode": ["|z| = 2.6"]})
    line = next(l for l in report(df).splitlines() if "2.6" in l)
    assert "\\|z\\| = 2.6" in line and line.count(" | ") == len(misses_columns(df)) - 1


def misses_columns(df):
    from orchestration.validation.confusion import misses
    return list(misses(df).columns)


def test_a_held_plant_sawtooth_is_not_chatter_a_fed_back_alternation_is():
    """The kinematic controller at 1 kHz beside a plant held 4 steps: its commands follow its own time for 4
    steps and jump with each new pose (a sawtooth reversing in 2 of 4 steps, the study's artifact); sampled
    where the pose changed the commands are smooth. A command alternating from pose to pose stays locked."""
    from orchestration.validation.outcome import POSE
    t = np.arange(10001) * 1e-3
    k = np.arange(t.size)
    pose = 0.1 * np.floor(k / 4) * 4e-3                 # the plant steps every 4th row
    saw = 0.2 + 0.01 * (k % 4) - 0.01 * np.floor(k / 4) * 1e-2
    frame = pd.DataFrame({"time": t, "kinematic.v_d": saw, "kinematic.omega_d": saw, "plant.X": pose,
                          "plant.Y": 0.0 * t, "plant.theta": 0.0 * t})
    assert alternation_share(frame, ("kinematic.v_d",), 5.0, 1e-3) == pytest.approx(0.5, abs=0.01)
    assert alternation_share(frame, ("kinematic.v_d",), 5.0, 1e-3, POSE) == 0.0
    flip = frame.assign(**{"kinematic.v_d": 0.2 + 0.05 * (-1.0) ** np.floor(k / 4)})
    assert alternation_share(flip, ("kinematic.v_d",), 5.0, 1e-3, POSE) == 1.0
    moving = frame.assign(**{"plant.X": 1e-3 * k})            # a plant as fast as the controller: no change
    assert alternation_share(moving, ("kinematic.v_d",), 5.0, 1e-3, POSE) == alternation_share(
        moving, ("kinematic.v_d",), 5.0, 1e-3)


def test_reachable_bounds_raise_x_and_theta_to_delta_d():
    """(105): paper-regulation-1's 1 mm is below delta_d(25 s) = 11.1 mm; Y~ keeps its bound; a bound above
    delta_d is kept."""
    from orchestration.sweep.metrics import reachable_bounds
    got = reachable_bounds({"X_err": 1e-3, "Y_err": 0.5e-3, "theta_err": 0.01}, 0.0111)
    assert got == {"X_err": 0.0111, "Y_err": 0.5e-3, "theta_err": 0.0111}
    assert reachable_bounds({"X_err": 0.012, "Y_err": 0.011, "theta_err": 0.02}, 0.004) == {
        "X_err": 0.012, "Y_err": 0.011, "theta_err": 0.02}
    settings = metric_settings({"names": ["outcome"], "bounds": "reachable"}, metrics=METRICS)
    assert settings.bounds == "reachable"
    with pytest.raises(ConfigError, match='"reachable"'):
        metric_settings({"names": ["outcome"], "bounds": "papers"}, metrics=METRICS)


def test_reclassify_from_the_rows_agrees_with_the_frames():
    """Classes computed again from what runs.csv keeps equal `classify_outcome` on the frames, with the same
    bounds; with bounds raised, a late error of 12 x the old bound (within 10 x the new) settles."""
    from orchestration.sweep.metrics import late_errors
    from orchestration.validation.outcome import reclassify
    frames = {"a": (_frame(err=1.2e-2, u=lambda t: 0.0 * t).assign(**{"kinematic.Y_err": 1e-4}), True), "b": (_frame(u=_chatter(12.0)), True),
              "c": (_frame(err=1e-4), False), "d": (_frame(err=5e-3, level="kinematic",
                                                            u=lambda t: 0.2 + 0.05 * (-1.0) ** np.arange(t.size)), True)}
    rows = []
    for rid, (frame, completed) in frames.items():
        got = _classify(frame, completed=completed)
        late = late_errors(frame, 5.0)
        rows.append({"run_id": rid, "status": "ok" if completed else "failed", **{f"late_{k}": v for k, v in late.items()},
                     **got})
    df = pd.DataFrame(rows).astype(str)
    same = reclassify(df, {rid: BOUNDS for rid in frames})
    assert same["outcome"].tolist() == df["outcome"].tolist() == ["diverged", "chatter-locked", "diverged",
                                                                 "chatter-locked"]
    raised = reclassify(df, {rid: {**BOUNDS, "X_err": 2e-3, "theta_err": 0.02} for rid in frames})
    assert raised["outcome"].tolist() == ["settled", "chatter-locked", "diverged", "chatter-locked"]
    assert float(raised.loc[0, "late_bound_ratio"]) == pytest.approx(6.0)


def test_predictions_written_before_the_runs_are_joined_by_hash(tmp_path):
    """`confusion --predictions`: the verdicts of a predictions file (orchestration.validation.predictions) join
    the rows of runs.csv by run hash; a run predicted stable that locks into chatter is a miss."""
    from orchestration.validation.confusion import confusion, main, misses, with_predictions
    runs = pd.DataFrame({"level": ["motor"] * 3, "outcome": ["chatter-locked", "diverged", "settled"],
                         "run_id": ["aa", "bb", "cc"], "scenario": "paper-tracking-1", "label": "x"})
    pred = pd.DataFrame({"run_hash": ["bb", "aa"], "predicted": ["unstable", "stable"], "reason": ["r1", "r2"],
                         "first_time": ["1.0", "nan"], "growth": ["30", "1"]})
    pred.to_csv(tmp_path / "p.csv", index=False)
    joined = with_predictions(runs, tmp_path / "p.csv")
    assert joined["predicted"].tolist() == ["stable", "unstable", ""]
    conf = confusion(joined)
    assert conf.stable_locked == 1 and conf.unchecked == 1 and not conf.done
    assert misses(joined)["outcome"].tolist() == ["chatter-locked"]
    runs.to_csv(tmp_path / "runs.csv", index=False)
    assert main([str(tmp_path / "runs.csv"), "--predictions", str(tmp_path / "p.csv")]) == 1


# ---------------------------------------------------------------------------------------------------------------
# the studies and their records (results/validation), and the tools' command lines

RECORDS = {
    "rate-events-holdout.predictions.csv": "b69d5d1e3b974e44a46f44ae83b4946b948f85463954b46d4f4e624cefaf794d",
    "rate-events-holdout.outcomes.csv": "8dbf16c9f8f1963f67ba2c7447527feff07bff147da4d29f1bb9b0566d75390c",
    "rate-events-holdout-2.predictions.csv": "ed42efebe5cb0f79a68a0d829eb28f3903d07262466c6de8c0ce7c95ec554614",
    "rate-events-holdout-2.outcomes.csv": "fdc4ae67e9213e29523286b0d846ba5393458e667f7ac76a2b8f14ab501877c9",
    "rate-events-holdout-3.predictions.csv": "7f3e88e72b5b43d070255ebda185094b904bb6ce14bf21cd17bc69577369366f",
    "rate-events-holdout-3.outcomes.csv": "76dc27b5ecdf363ee03788541c9f153a2a414f8142262965d602a5face810bb4",
    "rate-events-holdout-4.predictions.csv": "e9fa880ca021794fdd99946abe1edaa9001e7e6220e9ee7e676fbfa6ddc977df",
    "rate-events-holdout-4.outcomes.csv": "2cd16c063763ff3467e72c77ad94770e62ce4c212a305713995227fdb3fa9254",
}
"""The judged samples' records as committed when they were judged (the predictions written before the runs,
the outcomes read once; docs/validation.md cites them): their bytes never change."""


def test_the_judged_records_are_kept_byte_for_byte():
    import hashlib
    assert {p.name for p in VALIDATION_DIR.glob("*.csv")} == set(RECORDS)
    assert {name: hashlib.sha256((VALIDATION_DIR / name).read_bytes()).hexdigest() for name in RECORDS} == RECORDS
    for name in RECORDS:            # each beside its study, one row per run of it
        study = load_study(VALIDATION_DIR / (name.split(".")[0] + ".toml"), METRICS)
        assert len(pd.read_csv(VALIDATION_DIR / name)) == study.n_runs == 216


def test_the_validation_studies_parse_from_their_home_with_the_validation_metrics():
    assert list_studies() == ["rate-events-holdout", "rate-events-holdout-2", "rate-events-holdout-2-locks",
                              "rate-events-holdout-3", "rate-events-holdout-4", "rate-holdout", "rate-validation"]
    for name in list_studies():
        study = load_study(study_path(name), METRICS)
        assert study.n_runs == len(expand_study(study)) and "outcome" in study.metrics.names
        assert study.metrics.bounds == "reachable" and study.path.parent == VALIDATION_DIR
        head = study.path.read_text().split("\nname = ")[0]
        assert "issue" not in head and "--rule main" not in head and "orchestration.sweep" not in head
    assert load_study(study_path("rate-validation"), METRICS).metrics.names[-1] == "verdict"
    with pytest.raises(ConfigError, match="no study 'nope'.*rate-validation"):
        study_path("nope")


@pytest.mark.fmu
def test_the_held_out_studies_are_what_their_seeds_draw(ssmr_fmu_dir):
    """Each held-out study file is what `holdout_draw --seed SEED --name NAME` writes (its header names both),
    byte for byte: the runs judged are the ones the documented command draws. (If the scenarios' defaults
    change, a seed draws other runs: the committed sample stays the record; draw the next with a new seed.)"""
    import re
    from orchestration.validation.holdout_draw import draw, study_toml
    for name in ("rate-events-holdout", "rate-events-holdout-2", "rate-events-holdout-3", "rate-events-holdout-4"):
        text = (VALIDATION_DIR / f"{name}.toml").read_text()
        seed, named = re.search(r"holdout_draw --seed (\d+) --name ([\w-]+)`", text).groups()
        assert named == name
        assert study_toml(draw(int(seed), fmu_dir=ssmr_fmu_dir), int(seed), name) == text, name


def _one_error_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and "Traceback" not in err[0], err
    return err[0]


def test_the_tools_name_bad_input_in_one_line(tmp_path, capsys):
    from orchestration.validation import confusion, holdout_draw, predictions, rate_grid
    assert predictions.main(["no-such-study"]) == 2
    assert "no study 'no-such-study'" in _one_error_line(capsys)
    bad = tmp_path / "boundaries.json"
    bad.write_text("{not json")
    assert rate_grid.main(["--boundaries", str(bad), "--out", str(tmp_path / "x.toml")]) == 2
    _one_error_line(capsys)
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    assert holdout_draw.main(["--seed", "1", "--out", str(blocker / "x.toml")]) == 2   # no FMUs, or no such folder
    _one_error_line(capsys)
    assert confusion.main([str(tmp_path / "none.csv")]) == 2
    _one_error_line(capsys)
    with pytest.raises(SystemExit):
        holdout_draw.main(["--seed", "1", "--per-cell", "0"])
