"""CompactAllocator (Eq. 3.5–3.6): fit, evaluation, persistence, C export."""

import ctypes
import shutil
import subprocess

import numpy as np
import pytest

from magprobe.allocation import CompactAllocator, OptimalAllocator
from magprobe.allocation.compact import orientation_vectors, switch_mask


@pytest.fixture(scope="module")
def coarse(model):
    return CompactAllocator.fit(model, n_theta=7, n_phi=12, n_grid=3, basis="quadratic",
                                flag_tolerance=None)


def cube_cases(n, seed, h=45e-6):
    rng = np.random.default_rng(seed)
    p = rng.uniform(-h, h, (n, 3))
    d = rng.normal(size=(n, 3))
    return p, 10e-12 * d / np.linalg.norm(d, axis=1, keepdims=True)


def test_node_direction_matches_c_matrices(model, coarse):
    # at a grid orientation the interpolation weight sits on corner 00 of one cell
    th, ph = np.pi / 6, -np.pi / 3          # θ index 4, φ index 4 of the 7x12 grid
    d = orientation_vectors(th, ph)
    p = np.array([10e-6, -20e-6, 5e-6])
    u = coarse.solve(p, 4e-12 * d)
    c = coarse.c_matrices()[4, 4, 0]                    # (6, 4, 4)
    pbar = np.append(p, 1.0)
    np.testing.assert_allclose(u, 2e-6 * np.einsum("i,aij,j->a", pbar, c, pbar), rtol=1e-10)
    # at the centre it reproduces the exact solution there (LS on a grid through 0 is
    # not exact, but the Taylor form is)
    tay = CompactAllocator.fit(model, n_theta=7, n_phi=12, method="taylor", basis="quadratic",
                               flag_tolerance=None)
    ex = OptimalAllocator(model).solve(np.zeros(3), 4e-12 * d)
    ut = tay.solve(np.zeros(3), 4e-12 * d)
    np.testing.assert_allclose(np.abs(ut), np.abs(ex), rtol=1e-9, atol=1e-12)


def test_accuracy_improves_with_grid(model, coarse):
    """Force errors over the cube shrink with a finer orientation grid; LS beats Taylor
    in the corners (the seed's Fig. 3.3 observation).  Statistical: 3000 seeded cases."""
    finer = CompactAllocator.fit(model, n_theta=13, n_phi=24, n_grid=4, basis="quadratic",
                                 flag_tolerance=None)
    s1, _ = coarse.force_errors(n=3000, seed=1)
    s2, _ = finer.force_errors(n=3000, seed=1)
    assert s2["p99"] < s1["p99"] and s2["median"] < s1["median"]
    s3, _ = finer.force_errors(n=3000, seed=1, refine=2)
    assert s3["median"] < s2["median"] / 10
    tay = CompactAllocator.fit(model, n_theta=13, n_phi=24, method="taylor", basis="quadratic",
                               flag_tolerance=None)
    st, _ = tay.force_errors(n=3000, seed=1)
    assert s2["worst"] < st["worst"]
    # √|F| scaling is exact
    p, f = cube_cases(50, seed=2)
    np.testing.assert_allclose(finer.solve(p, 9 * f), 3 * finer.solve(p, f), rtol=1e-12)


def test_save_load_roundtrip(tmp_path, model, coarse):
    path = coarse.save(tmp_path / "table.npz")
    back = CompactAllocator.load(path, model=model)
    p, f = cube_cases(100, seed=3)
    np.testing.assert_array_equal(back.solve(p, f), coarse.solve(p, f))
    assert back.basis == coarse.basis and back.method == coarse.method
    with pytest.raises(ValueError, match="path"):
        CompactAllocator.load(tmp_path / "missing.npz")


def test_outside_cube_and_bad_input(model, coarse):
    with pytest.raises(ValueError, match="fitted cube"):
        coarse.solve([50e-6, 0, 0], [1e-12, 0, 0])
    fb = CompactAllocator(coarse.coef, coarse.half_width, model=model, outside="exact")
    u = fb.solve(np.array([[50e-6, 0, 0], [0, 0, 0]]), [1e-11, 0, 0])
    np.testing.assert_allclose(u[0], OptimalAllocator(model).solve([50e-6, 0, 0], [1e-11, 0, 0]))
    assert np.all(coarse.solve(np.zeros(3), np.zeros(3)) == 0)
    with pytest.raises(ValueError, match="F_d"):
        coarse.solve(np.zeros(3), [np.nan, 0, 0])
    with pytest.raises(ValueError, match="coef"):
        CompactAllocator(np.zeros((3, 3, 6, 10)), 45e-6)
    res = coarse.solve(np.zeros(3), [0, 0, 3e-9], saturate=True, full_output=True)
    assert res.saturated.item() and np.max(np.abs(res.inputs)) == pytest.approx(3.0)


@pytest.mark.skipif(shutil.which("cc") is None, reason="no C compiler")
@pytest.mark.parametrize("basis", ["quadratic", "quartic"])
def test_c_export_matches_python(tmp_path, model, basis):
    comp = CompactAllocator.fit(model, n_theta=5, n_phi=8, n_grid=4, basis=basis,
                                flag_tolerance=0.3, flag_samples=2)
    assert 0 < comp.flagged_fraction < 1
    h, c = comp.to_c(tmp_path, name="mpc")
    lib = tmp_path / "libmpc.so"
    subprocess.run(["cc", "-std=c99", "-O2", "-Wall", "-Werror", "-pedantic", "-shared", "-fPIC",
                    "-o", str(lib), str(c), "-lm"], check=True, capture_output=True)
    so = ctypes.CDLL(str(lib))
    p, f = cube_cases(2000, seed=4)
    f[0] = 0.0
    f[1] = [0, 0, 1e-11]                      # a pole of the orientation grid
    f[2] = [-1e-11, 0, 0]                     # φ = π, the seam
    out = np.zeros((len(p), 6))
    status = np.full(len(p), -1, dtype=np.intc)
    dp = ctypes.POINTER(ctypes.c_double)
    bad = so.mpc_solve_batch(len(p), np.ascontiguousarray(p).ctypes.data_as(dp),
                             np.ascontiguousarray(f).ctypes.data_as(dp), out.ctypes.data_as(dp),
                             status.ctypes.data_as(ctypes.POINTER(ctypes.c_int)))
    ref, want = comp.evaluate(np.ascontiguousarray(p), np.ascontiguousarray(f))
    np.testing.assert_array_equal(status, want)            # the same blocks are flagged
    assert bad == np.count_nonzero(want) and 0 < bad < len(p)
    scale = np.max(np.abs(ref), axis=1, keepdims=True)
    assert np.all(np.abs(out - ref) <= 1e-9 * np.maximum(scale, 1e-300))
    one = np.zeros(6)
    assert so.mpc_solve(np.array([60e-6, 0, 0]).ctypes.data_as(dp), f[3].ctypes.data_as(dp),
                        one.ctypes.data_as(dp)) == 1
    assert so.mpc_solve(np.array([np.nan, 0, 0]).ctypes.data_as(dp), f[3].ctypes.data_as(dp),
                        one.ctypes.data_as(dp)) == 2


def test_measurement_frame_fit(model):
    """The compact model of a measurement-frame model: positions and forces in {m}."""
    mm = model.with_(frame="measurement")
    comp = CompactAllocator.fit(mm, n_theta=7, n_phi=12, method="taylor")
    th, ph = np.pi / 6, -np.pi / 3
    d = orientation_vectors(th, ph) * 1e-11
    for r in (0.0, 3e-6):
        p = np.array([r, -r, 0.5 * r])
        u = comp.solve(p, d)
        err = np.linalg.norm(mm.force(p, u) - d) / 1e-11
        assert err < 1e-4, (r, err)


def test_switch_mask_hands_misses_to_the_exact_solver(tmp_path, model, coarse):
    """The validation mask flags the blocks where the fit misses: on independent cases
    the unflagged ones stay near the tolerance, the flagged ones are solved exactly
    (flagged="exact", the default with a model) or keep the estimate ("accept")."""
    plain = CompactAllocator(coarse.coef, coarse.half_width, basis=coarse.basis, model=model)
    comp = CompactAllocator(coarse.coef, coarse.half_width, basis=coarse.basis, model=model,
                            mask=switch_mask(plain, model, 0.08, 4, 0))
    np.testing.assert_array_equal(comp.mask, switch_mask(plain, model, 0.08, 4, 0))  # seeded
    assert comp.flagged == "exact" and plain.flagged_fraction == 0.0
    assert 0.05 < comp.flagged_fraction < 0.95
    s_all, _ = plain.force_errors(n=1500, seed=5)
    s_mask, err = comp.force_errors(n=1500, seed=5)
    assert s_all["worst"] > 0.08                           # the plain fit misses somewhere
    assert s_mask["worst_unflagged"] < s_all["worst"] and s_mask["worst"] < s_all["worst"]
    p, f = cube_cases(1500, seed=5)
    _, status = comp.evaluate(np.ascontiguousarray(p), np.ascontiguousarray(f))
    hand = status == 3
    assert 0 < hand.sum() < len(p) and abs(hand.mean() - s_mask["flagged_fraction"]) < 1e-12
    assert err[hand].max() < 1e-9                          # exact where flagged
    np.testing.assert_allclose(comp.solve(p[hand], f[hand]),
                               OptimalAllocator(model).solve(p[hand], f[hand]), atol=1e-12)
    keep = CompactAllocator(comp.coef, comp.half_width, basis=comp.basis, model=model,
                            mask=comp.mask, flagged="accept")
    np.testing.assert_array_equal(keep.solve(p, f), plain.solve(p, f))
    # the mask survives save/load; a table without one loads with nothing flagged
    back = CompactAllocator.load(comp.save(tmp_path / "t.npz"), model=model)
    np.testing.assert_array_equal(back.mask, comp.mask)
    # without the model the flagged blocks could only take the table's estimate: an
    # error naming model= (the defect: it loaded silently with flagged="accept")
    with pytest.raises(ValueError, match=r"model: .* flags \d+\.\d% of its blocks"):
        CompactAllocator.load(tmp_path / "t.npz")
    bare = CompactAllocator.load(tmp_path / "t.npz", flagged="accept")
    assert bare.flagged == "accept" and bare.flagged_fraction == comp.flagged_fraction
    np.savez(tmp_path / "old.npz", coef=comp.coef, meta=np.array(
        '{"half_width": 4.5e-05, "basis": "quadratic", "method": "ls", "limit": 3.0, '
        '"meta": {}, "format": "magprobe-compact-1"}'))
    assert CompactAllocator.load(tmp_path / "old.npz").flagged_fraction == 0.0
    with pytest.raises(ValueError, match="mask"):
        CompactAllocator(comp.coef, comp.half_width, basis="quadratic",
                          mask=np.zeros((2, 2), dtype=np.int64))
    with pytest.raises(TypeError, match="mask"):
        CompactAllocator(comp.coef, comp.half_width, basis="quadratic", mask=comp.mask * 1.0)


@pytest.mark.slow
def test_default_fit_worst_case_within_one_percent(model):
    """Issue 12 item 6: the default fit (quartic, 37x72, switch-region mask) keeps every
    one of 20k cases at 10 pN in the ±45 µm cube within 1 % force error (cases drawn
    independently of the fit's validation cases); about 15 % go to the exact solver
    (measured 14.8 %, worst 0.67 %)."""
    comp = CompactAllocator.fit(model)
    assert comp.basis == "quartic" and comp.meta["flag_tolerance"] == 0.005
    stats, _ = comp.force_errors(n=20000, seed=1)
    assert stats["worst"] <= 0.01, stats
    assert stats["worst_unflagged"] == stats["worst"]      # flagged cases are exact
    assert 0.0 < stats["flagged_fraction"] < 0.25, stats
