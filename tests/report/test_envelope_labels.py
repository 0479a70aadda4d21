"""The envelope polar panels: no radial tick label is crossed by a curve (checked on
the drawn figure: label boxes against the curves' pixel paths)."""

from __future__ import annotations

import numpy as np


def _crossings(ax):
    ax.figure.canvas.draw()
    hits = []
    for lab in ax.get_yticklabels():
        if not lab.get_text() or not lab.get_visible():
            continue
        box = lab.get_window_extent()
        for line in ax.lines:
            xy = line.get_transform().transform(np.column_stack(line.get_data()))
            # sample every segment densely in pixels
            t = np.linspace(0, 1, 25)[:, None, None]
            pts = (xy[:-1][None] * (1 - t) + xy[1:][None] * t).reshape(-1, 2)
            inside = ((pts[:, 0] >= box.x0) & (pts[:, 0] <= box.x1)
                      & (pts[:, 1] >= box.y0) & (pts[:, 1] <= box.y1))
            if inside.any():
                hits.append((lab.get_text(), line.get_label()))
    return hits


def test_radial_labels_are_not_crossed_by_the_envelopes():
    import matplotlib
    matplotlib.use("Agg", force=True)
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    from magprobe.experiments.common import controller_model
    from magprobe.report.allocation_figures import fig_envelopes
    fig = fig_envelopes(controller_model(), positions=((40e-6, 0, 0),), limits=(3.0,),
                        n_directions=24, infinity=False)
    FigureCanvasAgg(fig)
    polar = [ax for ax in fig.axes if ax.name == "polar"]
    assert len(polar) == 1
    for ax in polar:
        shown = [lab.get_text() for lab in ax.get_yticklabels()
                 if lab.get_text() and lab.get_visible()]
        assert len(shown) >= 3, shown              # the scale is still readable
        assert _crossings(ax) == []
