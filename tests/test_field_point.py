"""The compiled single-point point-charge kernel of field.py against finite differences
of the vectorized model and against the analytic field of a point source."""

import numpy as np

from magprobe import field as fk
from magprobe.actuator import Actuator


def test_distribution_point_against_point_source_and_finite_differences():
    act = Actuator.hexapole()
    charges = np.ascontiguousarray(act.charges)
    n = charges.shape[0]
    rng = np.random.default_rng(0)
    for p in rng.uniform(-60e-6, 60e-6, (5, 3)):
        s = np.empty((3, n))
        ds = np.empty((3, 3, n))
        fk.distribution_point(p, charges, s, ds)
        # a unit point source of flux at c_i: B = (p − c_i) / (4π|p − c_i|³)
        r = p - charges
        want = (r / (4 * np.pi * np.linalg.norm(r, axis=1)[:, None] ** 3)).T
        np.testing.assert_allclose(s, want, rtol=1e-13)
        # ∂S/∂p_b by central differences of the vectorized S
        h = 1e-9
        for b in range(3):
            e = np.zeros(3)
            e[b] = h
            fd = (fk.distribution_matrix(p + e, charges)
                  - fk.distribution_matrix(p - e, charges)) / (2 * h)
            np.testing.assert_allclose(ds[:, b, :], fd, rtol=1e-6,
                                       atol=1e-9 * np.abs(ds).max())
        # divergence-free and curl-free field of each source: ∂S/∂p traceless, symmetric
        np.testing.assert_allclose(np.trace(ds), 0.0, atol=1e-12 * np.abs(ds).max())
        np.testing.assert_allclose(ds, np.swapaxes(ds, 0, 1), rtol=1e-14)
