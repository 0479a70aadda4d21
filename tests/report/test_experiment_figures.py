"""The report's figures draw on the object API (no pyplot state) and embed as PNG."""

from types import SimpleNamespace

import numpy as np
from matplotlib.figure import Figure

from magprobe.control.loop import LoopResult
from magprobe.report import figures as rf
from magprobe.report.html import figure_to_data_uri


def _loop(n=50, seed=0):
    rng = np.random.default_rng(seed)
    z3, z6 = np.zeros((n, 3)), np.zeros((n, 6))
    return LoopResult(t=np.arange(n) * 1e-3, position=rng.normal(0, 3e-8, (n, 3)),
                      true_position=rng.normal(0, 3e-8, (n, 3)), desired_position=z3,
                      desired_force=z3, inputs=z6, currents=rng.normal(0, 0.1, (n, 6)),
                      hall_voltages=z6, flags=np.zeros(n, int), rate=1e3)


def test_figures_are_plain_figures_and_embed():
    res = {"optimal": _loop(seed=1), "constant": _loop(seed=2)}
    comp = SimpleNamespace(results=res, error_std={k: np.full(3, 3e-8) for k in res},
                           current_norm={"optimal": 0.15, "constant": 0.5})
    step = SimpleNamespace(t=np.linspace(0, 3e-3, 40), hall=np.ones((40, 6)),
                           setpoint=np.full(6, 0.5), rise_time=np.full(6, 2e-4))
    figs = [rf.tracking_figure(comp), rf.hall_step_figure(step)]
    for fig in figs:
        assert type(fig) is Figure and fig.axes
        assert any(ax.get_xlabel() for ax in fig.axes)          # units on the axes
        assert figure_to_data_uri(fig).startswith("data:image/png;base64,")
