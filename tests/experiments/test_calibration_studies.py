"""Truth-blind main job, delivered vs commanded, and the seed's calibration studies.

The studies run on the twin in quick form (shorter paths than the seed's) and are
slow-marked; their thresholds are the issue's (PHYSICS.md §10 seed numbers beside).
"""

import ast
from pathlib import Path

import numpy as np
import pytest

import magprobe.estimation.studies as estimation_studies
import magprobe.experiments as experiments_pkg
from magprobe.experiments.delivered import DIRECTIONS, STATES, delivered_force
from magprobe.experiments.settings import TrapSettings, pipeline_delay
from magprobe.experiments.twin_truth import twin_truth_settings
from magprobe.twin import TwinConfig

#: Attributes that hold the twin's truth; only the scoring module may read them.
TRUTH_ATTRS = {"true_drag", "effective_loop_delay", "true_model"}
SCORING_MODULES = {"twin_truth.py"}


def _truth_reads(tree):
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute):
            if node.attr in TRUTH_ATTRS:
                yield node.lineno, node.attr
            elif (node.attr.startswith("true_") and isinstance(node.value, ast.Name)
                  and node.value.id in {"config", "cfg", "plant"}):
                yield node.lineno, f"{node.value.id}.{node.attr}"


def test_nothing_in_experiments_reads_the_twin_truth_to_set_a_gain():
    folder = Path(experiments_pkg.__file__).parent
    files = sorted(folder.glob("*.py"))
    assert len(files) > 5
    files.append(Path(estimation_studies.__file__))      # the force-sensing studies too
    found = []
    for f in files:
        if f.name in SCORING_MODULES:
            continue
        hits = list(_truth_reads(ast.parse(f.read_text(), filename=str(f))))
        found += [f"{f.name}:{line} {what}" for line, what in hits]
    assert not found, found


def test_truth_scan_catches_a_truth_read():
    src = "kp = 0.4 * stability_limit(config.true_drag, plant.effective_loop_delay())\n" \
          "x = cfg.true_bias\n"
    hits = {what for _, what in _truth_reads(ast.parse(src))}
    assert hits == {"true_drag", "effective_loop_delay", "cfg.true_bias"}


def test_nominal_settings_are_priors_not_the_twin():
    st = TrapSettings.nominal(1606)
    cfg = TwinConfig.seed_1606()
    assert st.source == "nominal"
    # Stokes drag in water for the nominal bead, not the twin's (near-wall) 3.71e-8
    assert np.all(st.drag > 3.9e-8) and np.all(st.drag < 4.3e-8)
    assert not np.allclose(st.drag, cfg.true_drag, rtol=0.05)
    assert st.delay == pytest.approx(3.5 / 1606)
    assert pipeline_delay(200) == pytest.approx(2.5 / 200)
    np.testing.assert_allclose(st.kp(0.5), 0.5 * np.pi * st.drag / (2 * st.delay))
    # the controller's Hall gains are the nominal ones, not the twin's
    assert not np.allclose(st.hall_model.actuator.hall_gains, cfg.actuator.hall_gains,
                           rtol=0.2)


def test_settings_validate_their_inputs():
    st = TrapSettings.nominal()
    with pytest.raises(ValueError, match="drag"):
        TrapSettings(drag=[1e-8, -1e-8, 1e-8], delay=1e-3, current_model=st.current_model,
                     hall_model=st.hall_model)
    with pytest.raises(ValueError, match="delay"):
        TrapSettings(drag=st.drag, delay=0.0, current_model=st.current_model,
                     hall_model=st.hall_model)
    with pytest.raises(ValueError, match="current_model"):
        TrapSettings(drag=st.drag, delay=1e-3, current_model=st.hall_model,
                     hall_model=st.hall_model)
    with pytest.raises(TypeError, match="hall_model"):
        TrapSettings(drag=st.drag, delay=1e-3, current_model=st.current_model,
                     hall_model="nominal")
    with pytest.raises(ValueError, match="fraction"):
        st.kp(-0.1)


def test_settings_from_a_calibration_file(tmp_path):
    """A calibration.toml in the run folder sets drag, delay and the controller model."""
    from magprobe.calibration import Calibration
    from magprobe.experiments.stage_calibration import calibration_files, load_settings
    cal = Calibration(drag=[3.6e-8, 3.7e-8, 6.5e-8], loop_delay=2.8e-3,
                      force_model_name="current-nominal",
                      params={"gain_x": 1.2, "gain_y": 0.9, "gain_z": 1.5}, seed=3)
    cal.save(calibration_files(tmp_path, 1606)[0])
    st = load_settings(tmp_path, 1606)
    assert st.source == "calibration"
    np.testing.assert_allclose(st.drag, [3.6e-8, 3.7e-8, 6.5e-8])
    assert st.delay == pytest.approx(2.8e-3)
    np.testing.assert_allclose(st.current_model.gain, [1.2, 0.9, 1.5])
    assert load_settings(tmp_path, 200).source == "nominal"      # no 200 Hz file
    assert load_settings(None).source == "nominal"


def test_delivered_force_of_the_twins_own_model_is_the_commanded_one():
    """Without hysteresis the twin's own model delivers exactly what it commands (an
    identity check of the computation); the nominal model does not (issue: −z ≈ 0.39,
    −x ≈ 1.13, +x ≈ 0.81)."""
    cfg = TwinConfig.seed_1606(hysteresis=False)       # no remanence: any state will do
    own = delivered_force(cfg, twin_truth_settings(cfg).current_model, force=1e-12,
                          state="degaussed")
    np.testing.assert_allclose(own.ratio, 1.0, atol=2e-3)
    assert np.all(own.cross < 2e-3)
    nom = delivered_force(cfg, TrapSettings.nominal().current_model, force=1e-12,
                          state="degaussed")
    r = dict(zip(nom.directions, nom.ratio, strict=True))
    assert r["-z"] < 0.6 and r["-x"] > 1.05 and r["+x"] < 0.9, r
    assert nom.max_deviation > 0.3


def test_delivered_force_in_the_trapping_state_sees_no_remanence():
    """The operating state (the twin's demagnetised start, a 1.5 s trap with the
    controller) against the state right after the default incomplete degauss: the
    Hall-read remanence is ≈ 0 while trapping and ≈ 0.3 A after the degauss (a trap
    after the degauss does not undo it), and the nominal model delivers in the trapping
    state what it delivers on the twin without hysteresis, not the degaussed ratios.
    Measured (seed 0): trapping +x 0.81, −x 1.12, +z 0.93 (no hysteresis 0.81, 1.13,
    0.94); degaussed 1.46, 0.37, 2.58; remanence max 0.032 / 0.309 A (degauss then trap:
    0.257 A)."""
    cfg = TwinConfig.seed_1606()
    st = TrapSettings.nominal(1606)
    dirs = ("+x", "-x", "+z")
    res = {s: delivered_force(cfg, st.current_model, directions=dirs, state=s, settings=st)
           for s in STATES}
    ref = delivered_force(cfg.replace(hysteresis=False), st.current_model, directions=dirs,
                          state="degaussed")
    rem = {s: np.max(np.abs(r.remanence)) for s, r in res.items()}
    print({s: r.ratio for s, r in res.items()}, ref.ratio, rem)
    assert rem["trapping"] < 0.05 and rem["degaussed"] > 0.15, rem
    assert rem["degaussed-trapping"] > 3 * rem["trapping"], rem
    assert all(r.state == s for s, r in res.items())
    trap, deg = res["trapping"].ratio - ref.ratio, res["degaussed"].ratio - ref.ratio
    assert np.max(np.abs(trap)) < 0.1, trap
    assert np.max(np.abs(deg)) > 0.3 and np.max(np.abs(deg)) > 4 * np.max(np.abs(trap))


def test_delivered_force_rejects_bad_input():
    cfg = TwinConfig.seed_1606(mode="fast")
    model = TrapSettings.nominal().current_model
    with pytest.raises(ValueError, match="force"):
        delivered_force(cfg, model, force=-1e-12)
    with pytest.raises(ValueError, match="directions"):
        delivered_force(cfg, model, directions=("+w",))
    with pytest.raises(ValueError, match="state"):
        delivered_force(cfg, model, state="warm")
    with pytest.raises(ValueError, match="pretrap"):
        delivered_force(cfg, model, pretrap=0.0)


# ----------------------------------------------------------------------------- studies

@pytest.fixture(scope="module")
def water_study():
    from magprobe.experiments.calibration_studies import water_circles_study
    st = water_circles_study(quick=True, seed=1)
    print(st.report())
    return st


@pytest.mark.slow
def test_water_circles_after_the_default_incomplete_degauss(water_study):
    """(ii) on the default twin, whose degauss leaves the remanence of a full-scale
    excursion (``degauss_residual=1``: 3.6–4.2 % of full scale per pole; the
    dissertation's flux "does not start from zero due to remnant magnetization", Fig.
    4.25, and its trapping current→Hall curves are biased, Fig. 4.5).  The remanence
    does not reverse with the currents, so the two runs' force errors differ and the
    joint current-based fit cannot absorb them.

    Measured (quick, seed 1): hall 0.0615 vs current-scaled 0.1229 pN per point (seed
    0.087 vs 0.179); Hall residuals Gaussian (K² p = 0.46), current-based not
    (K² p = 5e-24); the true-K_I current model is off by 0.27 pN after the low-pass
    (floor 0.061 pN)."""
    st = water_study
    e_h, e_c = st.error_pN("hall"), st.error_pN("current-scaled")
    assert e_c > 1.9 * e_h, (e_h, e_c)
    ok, text = st.checks["Hall residuals close to Gaussian, current-based not"]
    assert ok, text
    assert st.fits["hall"].normality["pvalue"] > 0.01
    assert st.fits["current-scaled"].normality["pvalue"] < 1e-6
    # at the thermal floor: √(4k_BTγ·B) with B = 1/(4τ) for the τ = 0.05 s low-pass
    floor = np.sqrt(4 * 1.380649e-23 * 295 * np.mean(st.drag) / (4 * 0.05)) * 1e12
    assert e_h < 3 * floor, (e_h, floor)
    b = st.info["hysteresis_budget"]
    assert b["thermal_floor_pN"] == pytest.approx(floor, rel=1e-6)
    assert b["force_error_lowpassed_pN"] > 2 * b["thermal_floor_pN"], b


@pytest.mark.slow
def test_water_circles_remanence_aware_current_model_delivers_the_force(water_study):
    """The plain current-scaled fit under remanence has its gains shrunk (the controller's
    currents partly cancel the unmodelled remanent force): on a twin without remanence
    it delivers 1.75–2.73× the commanded 1 pN (measured, seed 1).  Fitted on I + I_r
    (the runs' remanence as Hall-measured equivalent currents; error 0.0778 pN, gains
    0.947, 0.948, 0.993) it is the controller's model and delivers within 10 % in every
    direction (measured, seed 1: 0.955–1.025)."""
    st = water_study
    fast = TwinConfig.seed_1606(mode="fast")
    rem = st.controller_fit("current-scaled")
    assert rem is st.remanence_fits["current-scaled"]
    assert rem.error_per_point < st.fits["current-scaled"].error_per_point
    plain = delivered_force(fast, st.fits["current-scaled"].model).ratio
    fixed = delivered_force(fast, rem.model).ratio
    print("plain", plain, "remanence-aware", fixed, st.info["remanence_current_A"])
    assert np.all(np.abs(fixed - 1) < 0.1), fixed
    assert np.min(plain) > 1.3, plain
    # I_r: the degauss pattern's alternating signs (+ − + − + −), tens of mA
    for i_r in st.info["remanence_current_A"]:
        assert np.all(np.sign(i_r) == [1, -1, 1, -1, 1, -1]), i_r
        assert np.all((np.abs(i_r) > 0.005) & (np.abs(i_r) < 0.2)), i_r


@pytest.mark.slow
def test_water_circles_hall_model_delivers_within_5_percent_after_the_degauss(water_study):
    """Issue 10's goal in the lab's state: right after the default incomplete degauss
    (hysteresis on, ≈ 0.3 A of Hall-read remanence), the Hall model fitted on the water
    circles, driving the Hall inner loop (set-points offset by the sensor offsets from
    two opposite degausses), delivers the commanded 1 pN within 5 % in all six
    directions, and the remanence-aware current model does not (the remanence is not in
    its inputs).  Both are truth-blind; the twin's true force only scores."""
    st = water_study
    cfg = TwinConfig.seed_1606()
    hall = delivered_force(cfg, st.fits["hall"].model, state="degaussed", seed=3)
    cur = delivered_force(cfg, st.controller_fit("current-scaled").model,
                          state="degaussed", seed=3)
    print("hall", hall.ratio, hall.cross, "current", cur.ratio, hall.remanence.max())
    assert np.max(np.abs(hall.remanence)) > 0.15, hall.remanence
    assert hall.max_deviation < 0.05, hall.ratio
    assert np.all(hall.cross < 0.05), hall.cross
    assert cur.max_deviation > 0.2, cur.ratio


@pytest.mark.slow
def test_water_circles_hall_beats_current_based_by_two_on_average(water_study):
    """The issue's check (Hall ≥ 2× better than current-based, seed 0.087 vs 0.179 pN,
    2.06) as the mean ratio over seeds 1–5: one seed's ratio scatters by ≈ 0.07
    (measured, quick study on the default twin — 1606 Hz, hysteresis on, current
    drive — seeds 1–5: 1.998, 2.134, 2.102, 2.017, 1.980; mean 2.046)."""
    from magprobe.experiments.calibration_studies import water_circles_study
    ratios = [water_study.error_pN("current-scaled") / water_study.error_pN("hall")]
    for seed in (2, 3, 4, 5):
        st = water_circles_study(quick=True, seed=seed)
        ratios.append(st.error_pN("current-scaled") / st.error_pN("hall"))
    print("ratios", np.round(ratios, 3), "mean", np.mean(ratios))
    assert np.mean(ratios) >= 2.0, ratios


@pytest.mark.slow
def test_water_circles_after_the_ideal_degauss_are_a_mirror():
    """With the ideal degauss (``degauss_residual=0``) the currents (~0.07 A rms) stay
    in the Rayleigh region of the odd-symmetric Preisach state and the reversed run is
    an exact mirror: the true-K_I current model is off by only 0.009 pN after the
    low-pass (measured, seed 1), far under the thermal floor (0.061 pN), and the Hall
    and current-based models read the same (0.0606 vs 0.0605 pN)."""
    from magprobe.experiments.calibration_studies import water_circles_study
    from magprobe.twin.magnetics import HysteresisParams
    cfg = TwinConfig.seed_1606(hysteresis_params=HysteresisParams(degauss_residual=0.0))
    st = water_circles_study(cfg, quick=True, seed=1)
    e_h, e_c = st.error_pN("hall"), st.error_pN("current-scaled")
    assert e_h <= e_c * 1.01, (e_h, e_c)
    b = st.info["hysteresis_budget"]
    assert b["force_error_lowpassed_pN"] < 0.3 * b["thermal_floor_pN"], b


@pytest.mark.slow
def test_glycerol_lines_error_decreases_nominal_measured_scaled():
    from magprobe.experiments.calibration_studies import glycerol_lines_study
    st = glycerol_lines_study(quick=True, seed=2,
                              models=("current-nominal", "current-measured", "current-scaled"))
    print(st.report())
    ok, text = st.checks["nominal > measured > scaled"]
    assert ok, text


@pytest.mark.slow
def test_large_force_langevin_hall_beats_linear_and_predicts():
    from magprobe.experiments.calibration_studies import large_force_study, prediction_study
    st = large_force_study(quick=True, seed=3)
    print(st.report())
    assert st.info["field_G_p99"] > 200
    ok, text = st.checks["Langevin-Hall ≥ 1.5× better than linear-Hall"]
    assert ok, text
    pred = prediction_study(st.fits, st.settings, quick=True, seed=4)
    print(pred.report())
    ok, text = pred.checks["Langevin-Hall predicts better than linear-Hall"]
    assert ok, text
    # the held-out error stays of the order of the fit's (no over-fitting)
    assert pred.prediction_pN("hall-langevin") < 3 * st.error_pN("hall-langevin")


def test_simulate_uses_a_calibration_file(tmp_path, capsys):
    """`magprobe simulate --calibration FILE`: K_p from the file's drag and delay, the
    log records where the settings came from; a bad file is a one-line error."""
    from magprobe.calibration import Calibration
    from magprobe.cli import main
    from magprobe.io import RunLog
    cal = tmp_path / "cal.toml"
    Calibration(drag=[3.6e-8, 3.7e-8, 6.5e-8], loop_delay=2.8e-3,
                force_model_name="current-nominal",
                params={"gain_x": 1.0, "gain_y": 1.0, "gain_z": 1.0}).save(cal)
    log = tmp_path / "run.h5"
    assert main(["simulate", "--duration", "0.3", "--calibration", str(cal), "--out",
                 str(log), "--kp-fraction", "0.4"]) == 0
    attrs = RunLog.load(log).parameters
    assert attrs["settings"] == "calibration"
    np.testing.assert_allclose(attrs["kp"], 0.4 * np.pi * np.array([3.6e-8, 3.7e-8, 6.5e-8])
                               / (2 * 2.8e-3))
    capsys.readouterr()
    bad = tmp_path / "bad.toml"
    bad.write_text("[calibration]\ndrag = 1\n")
    assert main(["simulate", "--duration", "0.3", "--calibration", str(bad), "--out",
                 str(tmp_path / "b.h5")]) != 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--calibration" in err[0], err


def test_delivered_figure_marks_the_other_states():
    """The figure's bars are the operating state; each other state adds one marker set
    per model, labelled once."""
    import matplotlib
    matplotlib.use("Agg")
    from magprobe.experiments.delivered import DeliveredComparison, DeliveredForce

    def df(label, state, r):
        return DeliveredForce(label, 1e-12, list(DIRECTIONS), np.zeros((6, 3)),
                              np.full(6, r), np.zeros(6), state)
    comp = DeliveredComparison(
        forces={"a": df("a", "trapping", 1.0), "b": df("b", "trapping", 0.9)},
        other_states={"degaussed": {"a": df("a", "degaussed", 1.5),
                                    "b": df("b", "degaussed", 0.5)}})
    ax = comp.plot().axes[0]
    marks = [ln for ln in ax.get_lines() if ln.get_marker() == "o"]
    assert len(marks) == 2
    np.testing.assert_allclose(sorted(np.concatenate([m.get_ydata() for m in marks])),
                               [0.5] * 6 + [1.5] * 6)
    assert [t.get_text() for t in ax.get_legend().get_texts()].count("degaussed") == 1
