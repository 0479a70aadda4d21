"""The Hall comparison figure: every dwell in the bar chart, averages only inside the
dwells' steady windows, a dwell a run did not reach marked."""

from __future__ import annotations

import numpy as np


class _Run:
    def __init__(self, rate, duration, offsets, seed):
        self.rate = rate
        self.t = np.arange(int(duration * rate)) / rate
        rng = np.random.default_rng(seed)
        self._err = rng.normal(0, 20e-9, (self.t.size, 3))
        for i, off in enumerate(offsets):
            self._err[(self.t >= i) & (self.t < i + 1)] += off

    def window(self, start=0.0, stop=None):
        return (self.t >= start) & (self.t < (np.inf if stop is None else stop))

    def tracking_error(self, true=True):
        return self._err


def test_hall_figure_shows_every_dwell():
    from magprobe.experiments.hall import HallComparison
    from magprobe.report.figures import hall_figure
    sp = np.array([[0, 0, 0], [10e-6, 0, 0], [0, -10e-6, 5e-6], [0, 0, 0]])
    off_c = np.array([[30e-9, 0, 0], [0, 40e-9, 0], [0, 0, 20e-9], [10e-9, 0, 0]])
    off_h = np.array([[2e-9, 0, 0], [3e-9, 0, 0], [np.nan] * 3, [np.nan] * 3])
    comp = HallComparison(setpoints=sp, offset_current=off_c, offset_hall=off_h,
                          std_current=np.zeros((4, 3)), std_hall=np.zeros((4, 3)),
                          remanent_flux=np.zeros(6), full_scale_flux=1.0, kp=np.ones(3),
                          results={"current": _Run(400, 4, off_c, 0),
                                   "hall": _Run(400, 2, off_h[:2], 1)},
                          offset_model=off_c / 2, dwell=1.0, settle=0.4)
    fig = hall_figure(comp)
    trace, bars = fig.axes
    assert [t.get_text().split("\n")[0] for t in bars.get_xticklabels()] == \
        ["P1", "P2", "P3", "P4"]
    assert len(bars.patches) == 3 * 4                      # three runs × every dwell
    heights = [p.get_height() for p in bars.patches[:4]]
    np.testing.assert_allclose(heights, np.linalg.norm(off_c, axis=1) * 1e9)
    stopped = [t for t in bars.texts if "run stopped" in t.get_text()]
    assert len(stopped) == 2                               # the Hall run's P3 and P4
    for line in trace.lines:                               # never across a set-point change
        x = np.asarray(line.get_xdata())
        assert np.all(np.floor(x) == np.floor(x[0])) and np.all(x % 1.0 >= 0.4)
    assert {t.get_text() for t in trace.texts} >= {"P1", "P2", "P3", "P4"}
