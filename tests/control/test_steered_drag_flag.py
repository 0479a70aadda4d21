"""The quick run's glycerol_lines log carried DRAG_JUMP flags: the steered run in the
twin's glycerol (no drag change at all) was flagged ~7 ms after each line's turn.  A
shorter steered glycerol run on the twin must carry none."""

import numpy as np
import pytest

from magprobe.schema import Flags


@pytest.mark.slow
def test_steered_glycerol_lines_carry_no_drag_jump():
    from magprobe.control import trajectories as tj
    from magprobe.experiments.calibration_studies import liquid_config, psd_settings, steer
    config = liquid_config()
    settings, _ = psd_settings(config, seed=1, duration=4.0)
    path = tj.star_lines(length=10e-6, speed=6.5e-6, n_lines=2)      # 4 turns, ~6 s
    res, t0 = steer(config, path, settings, seed=2, name="glycerol_lines")
    assert not res.stopped
    hits = np.flatnonzero(res.flags & int(Flags.DRAG_JUMP))
    assert hits.size == 0, np.round(res.t[hits] - t0, 3)
