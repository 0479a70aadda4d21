"""The named layout: shapes sized by n, views that write through, flat snapshots."""

import numpy as np
import pytest

from magprobe.twin.layout import (
    PARAM_FIELDS,
    STATE_FIELDS,
    flat_slices,
    new_params,
    new_state,
    view,
)


@pytest.mark.parametrize("n", [4, 6, 8])
def test_per_pole_fields_are_sized_by_n(n):
    st, par = new_state(n), new_params(n)
    for table, spec in ((st, STATE_FIELDS), (par, PARAM_FIELDS)):
        for name, shape, kind, _ in spec:
            want = () if shape == 0 else ((n,) if shape == "n" else (shape,))
            assert table.dtype[name].shape == want, name
            assert table.dtype[name].base == (np.float64 if kind == "f" else np.int64)
    assert len({f[0] for f in STATE_FIELDS}) == len(STATE_FIELDS)       # unique names


def test_views_write_through_and_flat_slices_find_the_fields():
    st = new_state(8)
    v = view(st)
    v.currents[:] = np.arange(8.0)
    v.inner_steps = 42
    v.ou_step = -1.0
    assert st["inner_steps"][0] == 42 and st["ou_step"][0] == -1.0
    np.testing.assert_array_equal(st["currents"][0], np.arange(8.0))
    assert v[0] is v                                 # what interpreted kernel code reads
    flat = st.view(np.float64)
    sl = flat_slices(st.dtype)
    np.testing.assert_array_equal(flat[sl["currents"]], np.arange(8.0))
    assert flat[sl["ou_step"]].tolist() == [-1.0]
