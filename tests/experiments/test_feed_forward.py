"""Feeding the calibrated remanence forward in current drive (TrapSettings.feed_forward)."""

from types import SimpleNamespace

import numpy as np

from magprobe.control.controllers import PController
from magprobe.actuator import Actuator
from magprobe.experiments.calibration_studies import remanence_current
from magprobe.experiments.common import run_standard_loop
from magprobe.experiments.delivered import delivered_force
from magprobe.experiments.hall import symmetric_hall_offsets
from magprobe.experiments.settings import TrapSettings
from magprobe.twin import Twin, TwinConfig

#: the calibrated remanence as equivalent currents of a quick ``magprobe run`` (seed 0,
#: mean of the two water-circle runs), A: the test's input
I_R = np.array([0.0297, -0.0488, 0.0297, -0.0456, 0.0536, -0.0468])


def _settings(feed_forward):
    st = TrapSettings.nominal(1606)
    return TrapSettings(st.drag, st.delay, st.current_model, st.hall_model,
                        remanence_current=I_R, feed_forward=feed_forward)


def test_delivered_force_applies_the_offset():
    """delivered_force adds the settings' offset to the allocated currents."""
    cfg = TwinConfig.seed_1606()
    st = _settings(True)
    r = delivered_force(cfg, st.current_model, directions=("+z",), seed=4,
                        offset=st.input_offset())
    plain = delivered_force(cfg, st.current_model, directions=("+z",), seed=4)
    zero = delivered_force(cfg, st.current_model, directions=("+z",), seed=4,
                           offset=np.zeros(6))
    np.testing.assert_array_equal(zero.delivered, plain.delivered)
    assert abs(r.ratio[0] - plain.ratio[0]) > 0.05          # the offset acts


def test_remanence_follows_the_applied_currents():
    """Why the feed-forward is off by default: in a trapping run from the twin's
    demagnetised start (no degauss, as the pipeline's trapping runs) the Hall-read
    remanence is small without the offset (after a degauss the trap does not undo the
    degauss's remanence: delivered.delivered_force, state="degaussed-trapping") and moves far from I_r with it (the iron follows the
    offset current), so a constant −I_r is not the remanence of the run it is applied
    in.  Measured (nominal model, K_p 0.45 of the limit, 1.5 s, seed 7): |I_r,run| ≤
    0.017 A without; with: 0.074, 0.069, 0.022, 0.054, −0.120, −0.121 A, |I_r,run − I_r|
    = 2.3 |I_r|.  (With the calibrated model, 3 s: ≤ 0.008 A without, −0.042, 0.042,
    −0.018, 0.035, −0.097, 0.055 A with.)"""
    cfg = TwinConfig.seed_1606()
    offsets = symmetric_hall_offsets(Twin(cfg, seed=99))
    recs = {}
    for ff in (False, True):
        st = _settings(ff)
        plant = Twin(cfg, seed=7)
        res = run_standard_loop(plant, PController(st.kp(0.45)), st.allocator(),
                                np.zeros(3), 1.5)
        assert not res.stopped
        w = res.window(0.5)
        recs[ff] = SimpleNamespace(currents=res.currents[w], hall_voltages=res.hall_voltages[w])
    act = Actuator.hexapole()                   # nominal Hall gains (the sensors' data sheet)
    read = {ff: remanence_current(r, offsets, act) for ff, r in recs.items()}
    assert np.max(np.abs(read[False])) < 0.5 * np.max(np.abs(I_R))
    assert np.linalg.norm(read[True] - I_R) > 1.5 * np.linalg.norm(I_R)
