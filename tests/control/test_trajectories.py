"""Trajectories: exact durations and speeds, dwell times, grid spacing, continuity."""

from __future__ import annotations

import numpy as np
import pytest

from magprobe.control import (
    Circle,
    Hold,
    Line,
    Sequence,
    circle,
    concatenate,
    grid_points,
    point_to_point,
    repeat_reversed,
    setpoints,
    stabilization_grid,
    star_lines,
    tracking_tour,
)


def fd_speed(traj, t, h=1e-4):
    return np.linalg.norm((traj(t + h) - traj(t - h)) / (2 * h), axis=-1)


@pytest.mark.parametrize("plane, axes", [("xy", (0, 1)), ("yz", (1, 2)), ("xz", (0, 2))])
def test_circle_speed_diameter_and_plane(plane, axes):
    c = np.array([1e-6, -2e-6, 3e-6])
    circ = Circle(c, 40e-6, 5e-6, plane, start_angle=0.3)
    assert circ.duration == pytest.approx(np.pi * 40e-6 / 5e-6, rel=1e-14)
    t = np.linspace(0.01, circ.duration - 0.01, 2001)
    p = circ(t)
    assert p.shape == (2001, 3)
    np.testing.assert_allclose(np.linalg.norm(p - c, axis=-1), 20e-6, rtol=1e-12)
    other = ({0, 1, 2} - set(axes)).pop()
    np.testing.assert_allclose(p[:, other], c[other], atol=1e-18)
    np.testing.assert_allclose(np.linalg.norm(circ.velocity(t), axis=-1), 5e-6, rtol=1e-12)
    np.testing.assert_allclose(fd_speed(circ, t), 5e-6, rtol=1e-6)
    np.testing.assert_allclose(circ.end, circ.start, atol=1e-18)  # closes after one turn
    # counter-clockwise in the plane's (first, second) axes
    i, j = axes
    r0, r1 = circ(0.0) - c, circ(0.1) - c
    assert r0[i] * r1[j] - r0[j] * r1[i] > 0


def test_line_speed_duration_and_clamping():
    a, b = np.zeros(3), np.array([3e-6, 4e-6, 0.0])
    ln = Line(a, b, 1e-6)
    assert ln.duration == pytest.approx(5.0, rel=1e-15) and ln.speed == pytest.approx(1e-6)
    t = np.linspace(0.1, 4.9, 50)
    np.testing.assert_allclose(fd_speed(ln, t), 1e-6, rtol=1e-9)
    np.testing.assert_allclose(ln(-1.0), a)
    np.testing.assert_allclose(ln(10.0), b)
    np.testing.assert_array_equal(ln.velocity(np.array([-1.0, 10.0])), 0.0)
    assert Line(a, b, duration=2.0).speed == pytest.approx(2.5e-6)
    with pytest.raises(ValueError, match="speed"):
        Line(a, b)
    with pytest.raises(ValueError, match="speed"):
        Line(a, b, -1.0)
    with pytest.raises(ValueError, match="end"):
        Line(a, [1.0, 2.0], 1.0)
    # vectorized over any shape of t
    assert ln(np.zeros((4, 5))).shape == (4, 5, 3)


def test_stabilization_grid_matches_fig_3_8():
    g = stabilization_grid()
    holds = g.holds()
    assert len(holds) == 75
    pts = np.array([h[2] for h in holds])
    np.testing.assert_allclose(pts, grid_points())
    for t0, t1, p, _ in holds:  # each point held exactly 10 s at its position
        assert t1 - t0 == pytest.approx(10.0, abs=1e-9)
        tt = np.linspace(t0, t1, 7)
        np.testing.assert_allclose(g(tt), np.broadcast_to(p, (7, 3)), atol=1e-18)
    # neighbours in the zig-zag are 10 µm apart within a layer; layers 10 µm apart
    steps = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    in_layer = np.ones(74, bool)
    in_layer[[24, 49]] = False
    np.testing.assert_allclose(steps[in_layer], 10e-6, rtol=1e-12)
    assert np.unique(pts[:, 2]).size == 3 and np.ptp(pts[:, 2]) == pytest.approx(20e-6)
    assert np.ptp(pts[:, 0]) == pytest.approx(40e-6) and np.ptp(pts[:, 1]) == pytest.approx(40e-6)
    # each layer starts at the lower-left corner and ends at the upper-right corner
    for layer in range(3):
        first, last = pts[25 * layer], pts[25 * layer + 24]
        assert first[0] == pts[:, 0].min() and first[1] == pts[:, 1].min()
        assert last[0] == pts[:, 0].max() and last[1] == pts[:, 1].max()
    # moves at 5 µm/s: 2 s between neighbours
    assert holds[1][0] - holds[0][1] == pytest.approx(2.0, rel=1e-12)
    assert g.max_jump() == 0.0  # continuous path
    t = np.linspace(0, g.duration, 200001)
    v = np.linalg.norm(g.velocity(t), axis=-1)
    assert np.all((v < 1e-20) | (np.abs(v - 5e-6) < 1e-15))
    dur = 75 * 10 + 3 * 24 * 2 + 3 * 40e-6 * np.sqrt(2) / 5e-6 + 2 * 2
    assert g.duration == pytest.approx(dur, rel=1e-12)
    assert holds[0][3] == (0, 0) and holds[-1][3] == (2, 24)


def test_point_to_point_fig_4_16():
    pts = np.array([[0, 0, 0], [10, 0, 0], [0, 10, 0], [-10, 0, 0], [0, -10, 0], [0, 0, 0]]) * 1e-6
    tr = point_to_point(pts, 10e-6, dwell=2.0)
    holds = tr.holds()
    assert [h[3] for h in holds] == [1, 2, 3, 4, 5]
    assert all(h[1] - h[0] == pytest.approx(2.0) for h in holds)
    legs = np.linalg.norm(np.diff(pts, axis=0), axis=1).sum()
    assert tr.duration == pytest.approx(legs / 10e-6 + 5 * 2.0, rel=1e-12)
    assert tr.max_jump() == 0.0
    np.testing.assert_allclose(tr.end, pts[-1], atol=1e-20)


def test_setpoints_step_and_concatenation():
    sp = setpoints([[0, 0, 0], [1e-6, 0, 0]], dwell=[1.0, 2.0])
    assert sp.duration == 3.0
    np.testing.assert_allclose(sp(np.array([0.5, 1.5, 2.9])), [[0, 0, 0], [1e-6, 0, 0],
                                                               [1e-6, 0, 0]])
    assert sp.max_jump() == pytest.approx(1e-6)
    seq = concatenate(Hold([0, 0, 0], 1.0), Line([0, 0, 0], [2e-6, 0, 0], 1e-6))
    assert isinstance(seq, Sequence) and seq.duration == pytest.approx(3.0)
    np.testing.assert_allclose(seq(2.0), [1e-6, 0, 0])
    both = seq + sp
    assert both.duration == pytest.approx(6.0)
    np.testing.assert_allclose(both(3.5), [0, 0, 0])


def test_star_lines_fig_2_14():
    st = star_lines(length=40e-6, speed=6.5e-6)
    assert st.max_jump() == 0.0
    assert st.duration == pytest.approx(12 * 80e-6 / 6.5e-6, rel=1e-12)
    t = np.linspace(0, st.duration, 100001)
    np.testing.assert_allclose(np.linalg.norm(st.velocity(t), axis=-1), 6.5e-6, rtol=1e-12)
    p = st(t)
    np.testing.assert_allclose(p[:, 2], 0.0)
    # 12 distinct directions through the centre, 15° apart
    crosses = [s for s in st.segments if s.label[1] == "cross"]
    ang = np.sort([np.degrees(np.arctan2(*(s.b - s.a)[[1, 0]])) % 180 for s in crosses])
    np.testing.assert_allclose(ang, np.arange(12) * 15.0, atol=1e-9)
    for s in crosses:  # through the centre
        assert np.linalg.norm(np.cross(s.a, s.b - s.a)) < 1e-20


def test_tracking_tour_fig_3_12():
    tour = tracking_tour(speed=5e-6, diameter=40e-6)
    assert tour.max_jump() < 1e-18
    circles = [s for s in tour.segments if isinstance(s, Circle)]
    assert [c.plane for c in circles] == ["xy"] * 3 + ["yz", "xz"] * 5
    np.testing.assert_allclose([c.center[2] for c in circles[:3]], [-5e-6, 0, 5e-6])
    assert all(c.diameter == pytest.approx(10e-6) for c in circles[3:])
    t = np.linspace(0, tour.duration, 200001)
    v = np.linalg.norm(tour.velocity(t), axis=-1)
    np.testing.assert_allclose(v[v > 0], 5e-6, rtol=1e-12)
    c = circle([0, 0, 0], 50e-6, 10e-6, "xz", approach_from=[0, 0, 0])
    assert c.max_jump() < 1e-18 and c.duration == pytest.approx(2.5 + np.pi * 5)


def test_reversed_currents_flag():
    tr = stabilization_grid(shape=(2, 2, 1), dwell=1.0)
    rr = repeat_reversed(tr)
    assert rr.duration == pytest.approx(2 * tr.duration)
    s = rr.current_sign(np.array([0.0, tr.duration * 0.5, tr.duration * 1.5]))
    np.testing.assert_array_equal(s, [1.0, 1.0, -1.0])
    assert not tr.reversed_currents and tr.with_reversed_currents().reversed_currents
    assert not tr.reversed_currents  # copies, the original is unchanged
    ln = Line([0, 0, 0], [1e-6, 0, 0], 1e-6).with_reversed_currents()
    assert ln.reversed_currents and ln.current_sign(0.5) == -1.0
    np.testing.assert_allclose(rr(np.array([0.3])), rr(np.array([0.3 + tr.duration])))


def test_bad_input():
    with pytest.raises(ValueError, match="plane"):
        Circle([0, 0, 0], 1e-6, 1e-6, "ab")
    with pytest.raises(ValueError, match="diameter"):
        Circle([0, 0, 0], -1e-6, 1e-6)
    with pytest.raises(ValueError, match="t"):
        Hold([0, 0, 0], 1.0)(np.nan)
    with pytest.raises(TypeError, match="segments"):
        Sequence([1, 2])
    with pytest.raises(ValueError, match="points"):
        point_to_point([[0, 0, 0]], 1e-6)
    with pytest.raises(ValueError, match="dwell"):
        stabilization_grid(dwell=0.0)


def test_to_dict_is_json():
    import json

    tr = repeat_reversed(tracking_tour())
    d = json.loads(json.dumps(tr.to_dict()))
    assert d["type"] == "Sequence" and d["duration"] == pytest.approx(tr.duration)
    assert d["segments"][1]["reversed_currents"] is True
    circ = d["segments"][0]["segments"][2]
    assert circ["type"] == "Circle" and circ["plane"] == "xy" and circ["radius"] == 20e-6
