"""Tests for LumenFixture: the shaft stays in the laryngoscope, the tip in its workspace.

The physics is checked with this file's own geometry: the constraint margins are computed by
sampling the shaft segment inside the tube, and the tool is moved as a rigid body under the
twist the fixture lets through.
"""

import math

import numpy as np
import pytest
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix

from uadt_drake.config import Safety
from uadt_drake.systems.lumen_fixture import (
    LUMEN_WALL, NONE, TIP_RADIUS, TIP_TOO_DEEP, TIP_TOO_SHALLOW, LumenFixture)

PARAMS = dict(lumen_radius=0.008, shaft_radius=0.002, clearance=0.001, lumen_length=0.12,
              tip_radius=0.007, tip_depth_range=(0.10, 0.142), margin=0.001, period=0.001)


def make_fixture(X_WL, *, lumen_radius, period, clearance, tip_radius, margin, **safety):
    """A LumenFixture from PARAMS' names (the Safety section's are longer); no speed limits."""
    return LumenFixture(Safety(lumen_clearance=clearance, tip_workspace_radius=tip_radius, fixture_margin=margin,
                               max_tip_speed=None, max_roll_speed=None, **safety),
                        X_WL=X_WL, lumen_radius=lumen_radius, period=period)
ALLOWANCE = 0.005              # lumen_radius - shaft_radius - clearance
LENGTH = PARAMS["lumen_length"]
MARGIN = PARAMS["margin"]
DEPTH_MIN, DEPTH_MAX = PARAMS["tip_depth_range"]

# (X_WL, R_WC): the laryngoscope at the world origin looking down W's x with the view
# aligned to it, and a tilted, displaced laryngoscope seen from an unrelated view.
FRAMES = [
    (RigidTransform(), RotationMatrix()),
    (RigidTransform(RollPitchYaw(0.3, -0.5, 1.1), [0.5, -0.2, 0.4]),
     RotationMatrix(RollPitchYaw(-0.2, 0.4, 2.0))),
]
FRAME_IDS = ["identity", "tilted"]


# Geometry, in the laryngoscope frame L ---------------------------------------------------
def shaft_pose(tilt, azimuth=0.0, insertion=0.13, entrance=(0.0, 0.0), roll=0.0):
    """R_LF, p_LF of a shaft through the entrance point (0, *entrance), tilted by ``tilt``
    from the axis towards the azimuth (0: +y, pi/2: +z), the tip ``insertion`` beyond it."""
    u = np.array([math.cos(tilt), math.sin(tilt) * math.cos(azimuth),
                  math.sin(tilt) * math.sin(azimuth)])
    R_LF = (RotationMatrix.MakeXRotation(azimuth) @ RotationMatrix.MakeZRotation(tilt)
            @ RotationMatrix.MakeXRotation(roll)).matrix()
    np.testing.assert_allclose(R_LF[:, 0], u, atol=1e-15)
    return R_LF, np.array([0.0, *entrance]) + insertion * u


def tilt_for_lumen_margin(g):
    """Tilt of a shaft through the entrance centre whose depth-``LENGTH`` point is ``g``
    from the wall allowance."""
    return math.atan((ALLOWANCE - g) / LENGTH)


def nearest_to_rcm(R_LF, p_LF):
    """{C}'s origin: the shaft point nearest the RCM, here the entrance centre."""
    u = R_LF[:, 0]
    return p_LF - p_LF.dot(u) * u


def margins(R_LF, p_LF):
    """[lumen, tip radial, tip too shallow, tip too deep] margins (m), >= 0 inside."""
    u = R_LF[:, 0]
    depth_F = p_LF[0]
    end = min(LENGTH, depth_F)
    depths = np.linspace(0.0, end, 241)
    points = p_LF + ((depths - depth_F) / u[0])[:, None] * u
    lumen = ALLOWANCE - np.hypot(points[:, 1], points[:, 2]).max()
    return np.array([lumen, PARAMS["tip_radius"] - math.hypot(p_LF[1], p_LF[2]),
                     depth_F - DEPTH_MIN, DEPTH_MAX - depth_F])


def rotation_exp(w, dt):
    angle = np.linalg.norm(w) * dt
    if angle == 0.0:
        return np.eye(3)
    k = w / np.linalg.norm(w)
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(angle) * K + (1 - math.cos(angle)) * K @ K


def move(R_LF, p_LF, p_LC, twist_L, dt):
    """Rigid motion of the tool under the twist [w; v of C's origin] (in L) held for dt."""
    R = rotation_exp(twist_L[:3], dt)
    return R @ R_LF, p_LC + R @ (p_LF - p_LC) + twist_L[3:] * dt


def margin_rates(R_LF, p_LF, p_LC, twist_L, h=1e-7):
    """d/dt of margins() under the twist, by finite difference."""
    return (margins(*move(R_LF, p_LF, p_LC, twist_L, h)) - margins(R_LF, p_LF)) / h


# The system, with everything given in L --------------------------------------------------
class Fixture:
    def __init__(self, frames, **overrides):
        self.X_WL, self.R_WC = frames
        self.system = make_fixture(self.X_WL, **{**PARAMS, **overrides})
        self.context = self.system.CreateDefaultContext()
        self.R_CL = (self.R_WC.inverse() @ self.X_WL.rotation()).matrix()

    def __call__(self, R_LF, p_LF, twist_L, p_LC=None):
        """Returns (admissible twist in L, status) for a twist [w; v of C] given in L."""
        p_LC = nearest_to_rcm(R_LF, p_LF) if p_LC is None else p_LC
        s = self.system
        s.GetInputPort("X_WF").FixValue(
            self.context, self.X_WL @ RigidTransform(RotationMatrix(R_LF), p_LF))
        s.GetInputPort("X_WC").FixValue(
            self.context, RigidTransform(self.R_WC, self.X_WL @ p_LC))
        twist_L = np.asarray(twist_L, float)
        s.GetInputPort("V_WC_C").FixValue(
            self.context, np.concatenate([self.R_CL @ twist_L[:3], self.R_CL @ twist_L[3:]]))
        V_C = np.array(s.GetOutputPort("V_WC_C_admissible").Eval(self.context))
        status = np.array(s.GetOutputPort("fixture_status").Eval(self.context))
        return np.concatenate([self.R_CL.T @ V_C[:3], self.R_CL.T @ V_C[3:]]), status


@pytest.fixture(params=FRAMES, ids=FRAME_IDS)
def fixture(request):
    return Fixture(request.param)


# Ports and parameters --------------------------------------------------------------------
def test_ports_and_feedthrough():
    system = make_fixture(RigidTransform(), **PARAMS)
    assert system.GetInputPort("V_WC_C").size() == 6
    assert system.GetOutputPort("V_WC_C_admissible").size() == 6
    assert system.GetOutputPort("fixture_status").size() == 3
    for i in range(3):
        for j in range(2):
            assert system.HasDirectFeedthrough(i, j)


@pytest.mark.parametrize("change", [dict(clearance=0.006), dict(margin=0.0), dict(period=-1.0),
                                    dict(tip_depth_range=(0.14, 0.10)), dict(clearance=-0.001)])
def test_rejects_bad_parameters(change):
    with pytest.raises(ValueError):
        make_fixture(RigidTransform(), **{**PARAMS, **change})


# Far from every boundary -------------------------------------------------------------------
def test_far_from_boundaries_the_twist_passes_bit_for_bit(fixture):
    rng = np.random.default_rng(1)
    R_LF, p_LF = shaft_pose(0.0, insertion=0.12)
    for _ in range(20):
        twist = rng.normal(size=6) * [1, 1, 1, 0.05, 0.05, 0.05]
        out, status = fixture(R_LF, p_LF, twist)
        # Bit-for-bit in the system's own frame C: the round trip through L is rounding.
        V_C = fixture.system.GetInputPort("V_WC_C").Eval(fixture.context)
        V_C_out = fixture.system.GetOutputPort("V_WC_C_admissible").Eval(fixture.context)
        assert np.array_equal(V_C, V_C_out)
        np.testing.assert_allclose(out, twist, atol=1e-15)
    assert status[0] == NONE
    # The tip is on the axis, 20 mm deeper than the minimum: its radial margin is smallest.
    np.testing.assert_allclose(status[1:], [ALLOWANCE, PARAMS["tip_radius"]], atol=1e-12)


def test_lateral_pivot_from_the_axis_passes_unchanged(fixture):
    # Shaft along the axis: a pivot about C moves the depth-LENGTH point sideways, but it is
    # 5 mm from the wall allowance, outside the 1 mm margin.
    R_LF, p_LF = shaft_pose(0.0)
    twist = np.array([0.0, 0.0, 0.2, 0.0, 0.0, 0.0])
    out, status = fixture(R_LF, p_LF, twist)
    np.testing.assert_allclose(out, twist, atol=1e-15)
    assert status[0] == NONE


# The lumen wall -------------------------------------------------------------------------
def test_pivot_away_from_the_wall_passes_unchanged(fixture):
    # At the boundary (margin 0) with the shaft tilted towards +y: a pivot about -z brings
    # the depth-LENGTH point back towards the axis, one about the shaft's tangent direction
    # slides it along the wall, a roll and an insertion do not move it radially.
    R_LF, p_LF = shaft_pose(tilt_for_lumen_margin(0.0))
    assert abs(margins(R_LF, p_LF)[0]) < 1e-12
    u = R_LF[:, 0]
    tangent_pivot = np.array([-u[1], u[0], 0.0])
    for w in ([0, 0, -0.3], 0.3 * tangent_pivot, 0.5 * u, [0, 0, -0.3] + 0.2 * tangent_pivot):
        twist = np.concatenate([w, 0.01 * u])
        out, status = fixture(R_LF, p_LF, twist)
        np.testing.assert_allclose(out, twist, atol=1e-15)
        assert status[0] == NONE
        # (>= 0 up to the finite difference's own second-order term, ~1e-8 here.)
        assert margin_rates(R_LF, p_LF, nearest_to_rcm(R_LF, p_LF), out)[0] >= -1e-7


def test_pivot_into_the_wall_is_stopped_at_the_boundary_and_its_tangential_part_passes(fixture):
    R_LF, p_LF = shaft_pose(tilt_for_lumen_margin(0.0))
    u = R_LF[:, 0]
    p_LC = nearest_to_rcm(R_LF, p_LF)
    tangent_pivot = np.array([-u[1], u[0], 0.0])
    outward = np.array([0.0, 0.0, 0.3])          # swings the depth-LENGTH point out along +y
    assert margin_rates(R_LF, p_LF, p_LC, np.r_[outward, 0, 0, 0])[0] < -0.03
    passes = np.concatenate([0.2 * tangent_pivot + 0.4 * u, 0.01 * u])
    out, status = fixture(R_LF, p_LF, np.r_[outward, 0, 0, 0] + passes)
    np.testing.assert_allclose(out, passes, atol=1e-12)
    assert status[0] == LUMEN_WALL
    assert abs(status[1]) < 1e-12
    assert abs(margin_rates(R_LF, p_LF, p_LC, out)[0]) < 1e-6
    # The pure outward pivot is stopped.
    out, _ = fixture(R_LF, p_LF, np.r_[outward, 0, 0, 0])
    np.testing.assert_allclose(out, 0.0, atol=1e-12)


@pytest.mark.parametrize("g", [0.25 * MARGIN, 0.5 * MARGIN, 0.9 * MARGIN])
def test_pivot_into_the_wall_is_slowed_in_proportion_within_the_margin(fixture, g):
    R_LF, p_LF = shaft_pose(tilt_for_lumen_margin(g), insertion=0.125)
    assert margins(R_LF, p_LF)[0] == pytest.approx(g, abs=1e-12)
    p_LC = nearest_to_rcm(R_LF, p_LF)
    twist = np.array([0.0, 0.0, 0.1, 0.0, 0.0, 0.0])
    out, status = fixture(R_LF, p_LF, twist)
    rate_in = margin_rates(R_LF, p_LF, p_LC, twist)[0]
    rate_out = margin_rates(R_LF, p_LF, p_LC, out)[0]
    # This pivot moves the depth-LENGTH point straight out: its outward speed is |v_p|.
    assert rate_in < -0.01
    assert rate_out == pytest.approx(g / MARGIN * rate_in, rel=1e-5)
    assert status[0] == LUMEN_WALL
    assert status[1] == pytest.approx(g, abs=1e-12)


def test_a_fast_approach_cannot_cross_the_wall_in_one_period(fixture):
    # (g / margin) |v_p| would cross within the period; the cap g / period holds it.
    g = 0.5 * MARGIN
    R_LF, p_LF = shaft_pose(tilt_for_lumen_margin(g))
    p_LC = nearest_to_rcm(R_LF, p_LF)
    twist = np.array([0.0, 0.0, 40.0, 0.0, 0.0, 0.0])         # ~5 m/s at depth LENGTH
    out, _ = fixture(R_LF, p_LF, twist)
    rate = margin_rates(R_LF, p_LF, p_LC, out)[0]
    assert rate == pytest.approx(-g / PARAMS["period"], rel=1e-3)


# The tip ----------------------------------------------------------------------------------
def test_insertion_past_the_deepest_depth_is_stopped_and_withdrawal_passes(fixture):
    R_LF, p_LF = shaft_pose(0.0, insertion=DEPTH_MAX)
    x = R_LF[:, 0]
    pivot = np.array([0.0, 0.1, -0.2])
    out, status = fixture(R_LF, p_LF, np.concatenate([pivot, 0.02 * x]))
    np.testing.assert_allclose(out, np.r_[pivot, 0, 0, 0], atol=1e-12)
    assert status[0] == TIP_TOO_DEEP
    assert abs(status[2]) < 1e-12
    withdraw = np.concatenate([pivot, -0.02 * x])
    out, status = fixture(R_LF, p_LF, withdraw)
    np.testing.assert_allclose(out, withdraw, atol=1e-15)
    assert status[0] == NONE


def test_withdrawal_past_the_shallowest_depth_is_stopped_and_insertion_passes(fixture):
    R_LF, p_LF = shaft_pose(0.0, insertion=DEPTH_MIN)
    x = R_LF[:, 0]
    out, status = fixture(R_LF, p_LF, np.concatenate([[0.3, 0, 0], -0.02 * x]))
    np.testing.assert_allclose(out, [0.3, 0, 0, 0, 0, 0], atol=1e-12)
    assert status[0] == TIP_TOO_SHALLOW
    out, status = fixture(R_LF, p_LF, np.concatenate([[0.3, 0, 0], 0.02 * x]))
    np.testing.assert_allclose(out, [0.3, 0, 0, *(0.02 * x)], atol=1e-15)
    assert status[0] == NONE


def test_insertion_is_slowed_in_proportion_near_the_deepest_depth(fixture):
    g = 0.25 * MARGIN
    R_LF, p_LF = shaft_pose(0.0, insertion=DEPTH_MAX - g)
    x = R_LF[:, 0]
    out, status = fixture(R_LF, p_LF, np.concatenate([[0, 0, 0], 0.02 * x]))
    np.testing.assert_allclose(out, [0, 0, 0, *(g / MARGIN * 0.02 * x)], atol=1e-12)
    assert status[0] == TIP_TOO_DEEP
    assert status[2] == pytest.approx(g, abs=1e-12)


def test_tip_radial_workspace(fixture):
    # A tighter tip workspace than the lumen allows, so that it binds first.
    tight = Fixture((fixture.X_WL, fixture.R_WC), tip_radius=0.004)
    R_LF, p_LF = shaft_pose(math.asin(0.004 / 0.13))           # tip 4 mm off the axis
    p_LC = nearest_to_rcm(R_LF, p_LF)
    assert margins(R_LF, p_LF)[0] > MARGIN                     # the lumen is not near
    outward = np.array([0.0, 0.0, 0.2, 0.0, 0.0, 0.0])
    assert margin_rates(R_LF, p_LF, p_LC, outward)[1] < -0.02
    out, status = tight(R_LF, p_LF, outward)
    assert status[0] == TIP_RADIUS
    assert abs(status[2]) < 1e-12
    # The tip's outward speed is gone. The projection is the nearest [w, s]: mostly less
    # pivot, a little withdrawal (with the shaft tilted out, withdrawing brings the tip in).
    assert abs(margin_rates(R_LF, p_LF, p_LC, out)[1]) < 1e-6
    x_out, _ = split(out, R_LF)
    assert 0 < x_out[2] < 0.2 and x_out[3] < 0
    assert np.linalg.norm(out) < np.linalg.norm(outward)
    inward = -outward
    out, status = tight(R_LF, p_LF, inward)
    np.testing.assert_allclose(out, inward, atol=1e-15)
    assert margin_rates(R_LF, p_LF, p_LC, inward)[1] > 0


def test_at_the_wall_and_the_shallowest_depth_both_hold_and_the_rest_passes(fixture):
    # The tip, shallower than the lumen's end, touches the wall allowance at the minimum
    # depth. Pivoting out and withdrawing is the corner where the two constraints' normals
    # meet at an obtuse angle: both rates must end at zero, and the pivot along the wall and
    # the roll, which move neither, must pass.
    tilt = math.atan(ALLOWANCE / DEPTH_MIN)
    R_LF, p_LF = shaft_pose(tilt, insertion=DEPTH_MIN / math.cos(tilt))
    np.testing.assert_allclose(margins(R_LF, p_LF)[[0, 2]], 0.0, atol=1e-12)
    u = R_LF[:, 0]
    p_LC = nearest_to_rcm(R_LF, p_LF)
    along = np.r_[0.2 * np.array([-u[1], u[0], 0.0]) + 0.3 * u, 0, 0, 0]
    twist = along + np.r_[0, 0, 0.2, -0.02 * u]
    rates = margin_rates(R_LF, p_LF, p_LC, twist)
    assert rates[0] < -0.01 and rates[2] < -0.01
    out, status = fixture(R_LF, p_LF, twist)
    np.testing.assert_allclose(out, along, atol=1e-9)
    rates = margin_rates(R_LF, p_LF, p_LC, out)
    assert rates[0] > -1e-6 and rates[2] > -1e-6
    assert status[0] in (LUMEN_WALL, TIP_TOO_SHALLOW)


def test_outside_a_wall_a_slide_along_it_is_turned_slightly_inward(fixture):
    # 0.1 mm beyond the allowance: no outward speed, and an inward one of
    # (|g| / margin) |v_p| (|n| = 1 / cos(tilt) for the sliding end) that brings it back,
    # paid for by a slightly slower slide, never by a larger command.
    g = -0.1 * MARGIN
    R_LF, p_LF = shaft_pose(tilt_for_lumen_margin(g))
    u = R_LF[:, 0]
    p_LC = nearest_to_rcm(R_LF, p_LF)
    twist = np.r_[0.2 * np.array([-u[1], u[0], 0.0]), 0, 0, 0]
    assert abs(margin_rates(R_LF, p_LF, p_LC, twist)[0]) < 1e-6
    out, status = fixture(R_LF, p_LF, twist)
    end = p_LF + ((LENGTH - p_LF[0]) / u[0]) * u
    v_p = np.linalg.norm(np.cross(twist[:3], end - p_LC))
    rate = margin_rates(R_LF, p_LF, p_LC, out)[0]
    assert rate == pytest.approx(-g / MARGIN * v_p / u[0], rel=1e-4)
    assert np.linalg.norm(out) <= np.linalg.norm(twist)
    assert np.linalg.norm(out) > 0.99 * np.linalg.norm(twist)
    assert status[0] == LUMEN_WALL and status[1] == pytest.approx(g, abs=1e-12)


# Properties -------------------------------------------------------------------------------
def random_pose(rng, spread=1.3):
    """A random shaft through (near) the entrance, in, near or somewhat beyond the bounds."""
    tilt = rng.uniform(0.0, spread * ALLOWANCE / LENGTH)
    return shaft_pose(tilt, azimuth=rng.uniform(-math.pi, math.pi),
                      insertion=rng.uniform(DEPTH_MIN - 0.003, DEPTH_MAX + 0.003),
                      entrance=rng.normal(scale=0.0005, size=2), roll=rng.uniform(-3, 3))


def split(twist_L, R_LF):
    """(x = [w, s], V_corr lateral velocity) of a twist given in L."""
    u = R_LF[:, 0]
    s = twist_L[3:].dot(u)
    return np.r_[twist_L[:3], s], twist_L[3:] - s * u


def test_never_larger_than_the_input_and_the_drift_correction_passes():
    rng = np.random.default_rng(7)
    fixtures = [Fixture(frames) for frames in FRAMES]
    reduced = 0
    for i in range(1500):
        R_LF, p_LF = random_pose(rng)
        twist = rng.normal(size=6) * np.r_[rng.uniform(0, 1, 3), rng.uniform(0, 0.05, 3)]
        twist[3:] *= rng.uniform() < 0.8                        # some with no v at all
        p_LC = nearest_to_rcm(R_LF, p_LF) + rng.normal(scale=1e-4) * R_LF[:, 0]
        out, status = fixtures[i % 2](R_LF, p_LF, twist, p_LC)
        assert np.linalg.norm(out) <= np.linalg.norm(twist) * (1 + 1e-12) + 1e-15
        x_in, corr_in = split(twist, R_LF)
        x_out, corr_out = split(out, R_LF)
        assert np.linalg.norm(x_out) <= np.linalg.norm(x_in) * (1 + 1e-12) + 1e-15
        np.testing.assert_allclose(corr_out, corr_in, atol=1e-15)
        reduced += status[0] != NONE
    assert reduced > 300                                        # the property was exercised


def test_drift_correction_alone_passes_even_outward():
    # A pure lateral translation (the mapper's drift correction) at the wall: the fixture
    # has no pivot or insertion to take from, and it never modifies V_corr.
    f = Fixture(FRAMES[1])
    R_LF, p_LF = shaft_pose(tilt_for_lumen_margin(0.0))
    u = R_LF[:, 0]
    twist = np.r_[0, 0, 0, 1e-3 * np.array([-u[1], u[0], 0.0])]   # lateral: towards +y
    assert margin_rates(R_LF, p_LF, nearest_to_rcm(R_LF, p_LF), twist)[0] < 0
    out, _ = f(R_LF, p_LF, twist)
    np.testing.assert_allclose(out, twist, atol=1e-15)


# The closed loop: rigid motion under the admissible twist ---------------------------------
def bisect(f, lo, hi, iterations=60):
    """The root of the increasing-or-decreasing f on [lo, hi] (f(lo), f(hi) of opposite sign)."""
    f_lo = f(lo)
    for _ in range(iterations):
        mid = 0.5 * (lo + hi)
        if (f(mid) > 0) == (f_lo > 0):
            lo, f_lo = mid, f(mid)
        else:
            hi = mid
    return lo if f_lo >= 0 else hi


def admissible_start(rng, on_wall, depth_bound):
    """A random admissible pose; ``on_wall``: the shaft touches the lumen allowance;
    ``depth_bound``: None, or the tip exactly at DEPTH_MIN or DEPTH_MAX."""
    while True:
        azimuth, roll = rng.uniform(-math.pi, math.pi, 2)
        entrance = rng.normal(scale=0.0005, size=2)
        insertion = rng.uniform(DEPTH_MIN, DEPTH_MAX)
        tilt = rng.uniform(0.0, 0.9 * ALLOWANCE / LENGTH)

        def pose(tilt, insertion):
            return shaft_pose(tilt, azimuth, insertion, entrance, roll)
        if on_wall:
            tilt = bisect(lambda t: margins(*pose(t, insertion))[0], 0.0, 0.1)
        if depth_bound is not None:
            insertion = bisect(lambda d: pose(tilt, d)[1][0] - depth_bound, 0.05, 0.2)
        R_LF, p_LF = pose(tilt, insertion)
        if margins(R_LF, p_LF).min() >= -1e-12:
            return R_LF, p_LF


def run(rng, fixture, steps, dt, speed, start, k=20.0):
    """Moves the tool for ``steps`` periods of ``dt`` under random commands (a persistent
    pivot and insertion plus as much noise, and the mapper's drift correction towards the
    RCM at gain ``k``); returns the margins after every step and the status codes."""
    R_LF, p_LF = start
    scale = np.array([speed, speed, speed, 0.1 * speed])
    bias = rng.normal(size=4) * scale
    history, codes = [], []
    for _ in range(steps):
        u = R_LF[:, 0]
        p_LC = nearest_to_rcm(R_LF, p_LF)
        x = bias + rng.normal(size=4) * scale
        twist = np.concatenate([x[:3], x[3] * u - k * p_LC])   # the RCM is L's origin
        out, status = fixture(R_LF, p_LF, twist)
        R_LF, p_LF = move(R_LF, p_LF, p_LC, out, dt)
        history.append(margins(R_LF, p_LF))
        codes.append(int(status[0]))
    return np.array(history), codes


@pytest.mark.parametrize("frames", FRAMES, ids=FRAME_IDS)
def test_small_steps_never_violate_the_constraints(frames):
    # Commands up to ~1 rad/s of pivot (~0.1 m/s at the lumen's end) and ~4 cm/s of
    # insertion, from starts in the tube, on its wall and at both depth bounds.
    dt = 1e-4
    fixture = Fixture(frames, period=dt)
    rng = np.random.default_rng(11)
    worst, codes = np.inf, set()
    for on_wall in (False, True):
        for depth_bound in (None, DEPTH_MIN, DEPTH_MAX):
            start = admissible_start(rng, on_wall, depth_bound)
            history, c = run(rng, fixture, steps=500, dt=dt, speed=0.4, start=start)
            worst = min(worst, history.min())
            codes.update(c)
    assert worst >= -1e-6
    assert {LUMEN_WALL, TIP_TOO_SHALLOW, TIP_TOO_DEEP} <= codes    # every wall was reached


def test_riding_the_wall_at_the_control_period_does_not_creep_out():
    # At 1 ms a twist held for one period moves the point on a chord: sliding along the
    # curved wall ends each step ~(v h)^2 / (2 R) outside (2.5e-7 m at 5 cm/s over a 5 mm
    # allowance; 5e-4 m over these 2000 steps if nothing pulled it back). The recovery
    # in the rule holds the overshoot near margin v h / (2 R) = 5e-6 m.
    dt = 1e-3
    fixture = Fixture(FRAMES[1], period=dt)
    R_LF, p_LF = shaft_pose(tilt_for_lumen_margin(0.0))
    worst, turned = 0.0, 0.0

    def lumen_end(R_LF, p_LF):
        u = R_LF[:, 0]
        return p_LF + ((LENGTH - p_LF[0]) / u[0]) * u

    for _ in range(2000):
        p_LC = nearest_to_rcm(R_LF, p_LF)
        end = lumen_end(R_LF, p_LF)
        radial = np.array([0.0, end[1], end[2]]) / math.hypot(end[1], end[2])
        tangent = np.cross([1.0, 0.0, 0.0], radial)
        # Slide along the wall at 5 cm/s while pushing into it at 2.5 cm/s.
        r = end - p_LC
        w = np.cross(r, 0.05 * tangent + 0.025 * radial) / r.dot(r)
        out, _ = fixture(R_LF, p_LF, np.r_[w, 0, 0, 0])
        R_LF, p_LF = move(R_LF, p_LF, p_LC, out, dt)
        new_end = lumen_end(R_LF, p_LF)
        turned += math.atan2(np.cross(end, new_end)[0], end[1:].dot(new_end[1:]))
        worst = min(worst, margins(R_LF, p_LF)[0])
    assert turned > 3 * 2 * math.pi                            # it went round the wall
    assert worst >= -1e-5
    assert worst < -1e-7                                       # (and it is the creep we see)


def test_fast_margins_equal_the_constraint_geometry():
    """The per-tick shortcut (scalar margins, no geometry) agrees with the full computation."""
    from uadt_drake.systems.lumen_fixture import FixtureParams, constraint_geometry, constraint_margins

    params = FixtureParams(lumen_allowance=0.005, lumen_length=0.12, tip_radius=0.007, depth_min=0.1,
                           depth_max=0.142, margin=0.001, period=0.001)
    rng = np.random.default_rng(3)
    for _ in range(500):
        p = np.array([rng.uniform(0.0, 0.2), rng.normal(0, 0.006), rng.normal(0, 0.006)])
        x = np.array([1.0, rng.normal(0, 0.2), rng.normal(0, 0.2)])
        x /= np.linalg.norm(x)
        fast = constraint_margins(p, x, params)
        full = [c[1] for c in constraint_geometry(p, x, params)]
        np.testing.assert_allclose(fast, full, atol=1e-15)
