"""Tests for RcmMapper / map_twist: equations (1)-(5), the RCM-constrained tool twist.

Conventions (see uadt_drake/systems/rcm_mapper.py): V_in = [w_in; v_in] in {in}; the output
V_WC_C = [w_C; v_C] is the tool's spatial velocity about C's origin (the shaft point
closest to the nominal RCM), expressed in the view frame C; F's x axis is the shaft,
pointing to the tip.
"""

import math

import numpy as np
import pytest
from pydrake.common import RandomGenerator
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix, UniformlyRandomRotationMatrix

from uadt_drake.config import Mapping
from uadt_drake.systems.rcm_mapper import RcmMapper, map_twist

I3 = RotationMatrix()
ROT_Z_180 = RotationMatrix.MakeZRotation(math.pi)


def make_mapper(*, alpha_t=1.0, alpha_r=1.0, R_C_in=I3, R_WC=I3, rcm_distance=0.1, k=0.0,
                min_lever=0.01):
    mapping = Mapping(alpha_t=alpha_t, alpha_r=alpha_r, R_C_in_rpy_deg=np.rad2deg(RollPitchYaw(R_C_in).vector()).tolist(),
                      rcm_distance=rcm_distance, k=k, min_lever=min_lever)
    return RcmMapper(mapping, R_WC=R_WC, period=0.001)


def twist(w=(0, 0, 0), v=(0, 0, 0)):
    return np.concatenate([np.asarray(w, float), np.asarray(v, float)])


def run(mapper, V_in, X_WF, p_W_rcm, context=None, enabled=1.0):
    """Fixes the inputs and the nominal RCM point; returns all four outputs."""
    context = context or mapper.CreateDefaultContext()
    mapper.GetInputPort("V_in").FixValue(context, np.asarray(V_in, float))
    mapper.GetInputPort("X_WF").FixValue(context, X_WF)
    mapper.GetInputPort("enabled").FixValue(context, np.array([enabled]))
    mapper.set_nominal_rcm(context, p_W_rcm)
    V = np.array(mapper.GetOutputPort("V_WC_C").Eval(context))
    return dict(w=V[:3], v=V[3:], X_WC=mapper.GetOutputPort("X_WC").Eval(context),
                p_W_rcm=np.array(mapper.GetOutputPort("p_W_rcm").Eval(context)),
                rcm_error=mapper.GetOutputPort("rcm_error").Eval(context)[0])


# Tip F at (0.1, 0, 0), R_WF = I (shaft along +x_W), nominal RCM at the origin:
# s = (p_rcm - p_WF)·x_F = (-0.1, 0, 0)·(1, 0, 0) = -0.1 -> lever l = 0.1; p_WC = p_WF + s x_F = 0.
TIP = RigidTransform(I3, [0.1, 0.0, 0.0])
ORIGIN = np.zeros(3)


# --------------------------------------------------------------------- hand-computed cases
def test_lateral_y_hand_motion_pivots_about_z():
    # v_F = (0, 0.01, 0); eq. 3: w_F = (roll, -v_z/l, v_y/l) = (0, 0, 0.01/0.1) = (0, 0, 0.1);
    # eq. 5: v_F = (v_x, k Delta_y, k Delta_z) = 0.
    # Check: tip velocity w x (p_WF - p_WC) = (0, 0, 0.1) x (0.1, 0, 0) = (0, 0.01, 0).
    out = run(make_mapper(), twist(v=(0, 0.01, 0)), TIP, ORIGIN)
    np.testing.assert_allclose(out["w"], [0, 0, 0.1], atol=1e-15)
    np.testing.assert_allclose(out["v"], [0, 0, 0], atol=1e-15)


def test_lateral_z_hand_motion_pivots_about_minus_y():
    # w_F = (0, -0.01/0.1, 0) = (0, -0.1, 0); tip: (0, -0.1, 0) x (0.1, 0, 0) = (0, 0, 0.01).
    out = run(make_mapper(), twist(v=(0, 0, 0.01)), TIP, ORIGIN)
    np.testing.assert_allclose(out["w"], [0, -0.1, 0], atol=1e-15)
    np.testing.assert_allclose(out["v"], [0, 0, 0], atol=1e-15)


def test_insertion_passes_along_the_shaft():
    # v_F = (0.01, 0, 0): no lateral part -> w_F = 0; v_F,x = 0.01 passes.
    out = run(make_mapper(), twist(v=(0.01, 0, 0)), TIP, ORIGIN)
    np.testing.assert_allclose(out["w"], [0, 0, 0], atol=1e-15)
    np.testing.assert_allclose(out["v"], [0.01, 0, 0], atol=1e-15)


def test_roll_about_the_shaft_passes():
    # w_C = (0.2, 0, 0); roll = x_F·w_C = 0.2; no translation.
    out = run(make_mapper(), twist(w=(0.2, 0, 0)), TIP, ORIGIN)
    np.testing.assert_allclose(out["w"], [0.2, 0, 0], atol=1e-15)
    np.testing.assert_allclose(out["v"], [0, 0, 0], atol=1e-15)


def test_hand_pitch_and_yaw_are_not_used():
    # w_in = (0, 0.3, 0.4) is perpendicular to the shaft: roll = 0, and eq. 3 uses only v.
    out = run(make_mapper(), twist(w=(0, 0.3, 0.4)), TIP, ORIGIN)
    np.testing.assert_allclose(out["w"], [0, 0, 0], atol=1e-15)
    np.testing.assert_allclose(out["v"], [0, 0, 0], atol=1e-15)


def test_combined_motion_superposes():
    # The map is linear in V_in: insertion 0.01 + lateral y 0.01 + roll 0.2 + pitch 0.3
    # -> w = (0.2, 0, 0.1), v = (0.01, 0, 0).
    out = run(make_mapper(), twist(w=(0.2, 0.3, 0), v=(0.01, 0.01, 0)), TIP, ORIGIN)
    np.testing.assert_allclose(out["w"], [0.2, 0, 0.1], atol=1e-15)
    np.testing.assert_allclose(out["v"], [0.01, 0, 0], atol=1e-15)


def test_scaling_and_R_C_in_rotz_180():
    # alpha_t = 0.2, alpha_r = 0.5, R_C_in = RotZ(180°) = diag(-1, -1, 1).
    # v_in = (0.01, 0.02, 0.03) -> R v_in = (-0.01, -0.02, 0.03) -> *0.2 = (-0.002, -0.004, 0.006)
    # w_in = (0.4, 0, 0)       -> R w_in = (-0.4, 0, 0)           -> *0.5 = (-0.2, 0, 0)
    # eq. 3 (l = 0.1): w_F = (-0.2, -0.006/0.1, -0.004/0.1) = (-0.2, -0.06, -0.04)
    # eq. 5: v_F = (-0.002, 0, 0)
    mapper = make_mapper(alpha_t=0.2, alpha_r=0.5, R_C_in=ROT_Z_180)
    out = run(mapper, twist(w=(0.4, 0, 0), v=(0.01, 0.02, 0.03)), TIP, ORIGIN)
    np.testing.assert_allclose(out["w"], [-0.2, -0.06, -0.04], atol=1e-15)
    np.testing.assert_allclose(out["v"], [-0.002, 0, 0], atol=1e-15)


def test_view_frame_rotation():
    # R_WC = RotZ(90°): C's x is W's y. Shaft along +y_W (R_WF = RotZ(90°)), tip at
    # (0, 0.1, 0), RCM at the origin -> lever 0.1, and F = C so x_F in C is (1, 0, 0).
    # v_in = (0, 0.01, 0) (C's y, lateral) -> w_C = (0, 0, 0.1) as in the first case.
    R = RotationMatrix.MakeZRotation(math.pi / 2)
    out = run(make_mapper(R_WC=R), twist(v=(0, 0.01, 0)), RigidTransform(R, [0, 0.1, 0]), ORIGIN)
    np.testing.assert_allclose(out["w"], [0, 0, 0.1], atol=1e-15)
    np.testing.assert_allclose(out["v"], [0, 0, 0], atol=1e-15)
    np.testing.assert_allclose(out["X_WC"].rotation().matrix(), R.matrix())


def test_drift_correction():
    # Nominal RCM at (0, 0.001, -0.002), shaft the x axis, tip at (0.1, 0, 0), k = 20:
    # s = (-0.1, 0.001, -0.002)·(1, 0, 0) = -0.1 -> l = 0.1, p_WC = (0.1, 0, 0) - 0.1 x = 0.
    # Delta = R_FW (p_rcm - p_WC) = (0, 0.001, -0.002)
    # eq. 5: v_F = (0, 20*0.001, 20*(-0.002)) = (0, 0.02, -0.04); no hand motion -> w = 0.
    # rcm_error = |(0, 0.001, -0.002)| = sqrt(1e-6 + 4e-6).
    p_rcm = np.array([0.0, 0.001, -0.002])
    out = run(make_mapper(k=20.0), twist(), TIP, p_rcm)
    np.testing.assert_allclose(out["v"], [0, 0.02, -0.04], atol=1e-15)
    np.testing.assert_allclose(out["w"], [0, 0, 0], atol=1e-15)
    assert out["rcm_error"] == pytest.approx(math.sqrt(0.001**2 + 0.002**2), abs=1e-15)
    np.testing.assert_allclose(out["X_WC"].translation(), [0, 0, 0], atol=1e-15)
    np.testing.assert_array_equal(out["p_W_rcm"], p_rcm)


def test_drift_correction_ignores_the_insertion_offset():
    # The RCM also 0.03 further along the shaft, (-0.03, 0.001, -0.002): s = -0.13, l = 0.13,
    # p_WC = (0.1 - 0.13, 0, 0) = (-0.03, 0, 0); Delta is still (0, 0.001, -0.002).
    out = run(make_mapper(k=20.0), twist(), TIP, [-0.03, 0.001, -0.002])
    np.testing.assert_allclose(out["v"], [0, 0.02, -0.04], atol=1e-15)
    np.testing.assert_allclose(out["X_WC"].translation(), [-0.03, 0, 0], atol=1e-15)


def test_drift_with_k_zero_is_not_corrected():
    out = run(make_mapper(k=0.0), twist(), TIP, [0.0, 0.001, -0.002])
    np.testing.assert_allclose(out["v"], [0, 0, 0], atol=1e-15)
    assert out["rcm_error"] == pytest.approx(math.sqrt(5e-6), abs=1e-15)


@pytest.mark.parametrize("enabled", [0.0, 0.5, float("nan")])
def test_disabled_outputs_zero_twist_even_with_drift(enabled):
    # Pedals released: neither the hand twist nor the drift correction (which alone would
    # give v = (0, 0.02, -0.04), see above) moves the robot; the geometry is still reported.
    out = run(make_mapper(k=20.0), twist(w=(0.2, 0, 0), v=(0.01, 0.01, 0.01)), TIP,
              [0.0, 0.001, -0.002], enabled=enabled)
    np.testing.assert_array_equal(out["w"], np.zeros(3))
    np.testing.assert_array_equal(out["v"], np.zeros(3))
    assert out["rcm_error"] == pytest.approx(math.sqrt(5e-6), abs=1e-15)
    np.testing.assert_allclose(out["X_WC"].translation(), [0, 0, 0], atol=1e-15)


def test_enable_toggles_in_the_same_context():
    mapper = make_mapper(k=20.0)
    context = mapper.CreateDefaultContext()
    p_rcm = [0.0, 0.001, -0.002]
    for enabled, expected_v in ((1.0, [0, 0.02, -0.04]), (0.0, [0, 0, 0]), (1.0, [0, 0.02, -0.04])):
        out = run(mapper, twist(), TIP, p_rcm, context, enabled=enabled)
        np.testing.assert_allclose(out["v"], expected_v, atol=1e-15)


def test_lever_follows_the_geometry():
    # Tip at (0.15, 0, 0): l = 0.15; v_in = (0, 0.01, 0.02)
    # -> w_F = (0, -0.02/0.15, 0.01/0.15) = (0, -0.13333.., 0.06666..)
    out = run(make_mapper(), twist(v=(0, 0.01, 0.02)), RigidTransform(I3, [0.15, 0, 0]), ORIGIN)
    np.testing.assert_allclose(out["w"], [0, -0.02 / 0.15, 0.01 / 0.15], rtol=1e-14)
    np.testing.assert_allclose(out["v"], [0, 0, 0], atol=1e-15)
    # Tip speed: |w| * l = the commanded lateral speed |(0.01, 0.02)|.
    assert np.linalg.norm(out["w"]) * 0.15 == pytest.approx(math.hypot(0.01, 0.02), rel=1e-14)


def test_lever_recomputed_in_the_same_context():
    mapper = make_mapper()
    context = mapper.CreateDefaultContext()
    out = run(mapper, twist(v=(0, 0.01, 0)), TIP, ORIGIN, context)
    np.testing.assert_allclose(out["w"], [0, 0, 0.1], atol=1e-15)
    # After insertion to 0.2 m the same hand motion gives half the rate: 0.01/0.2 = 0.05.
    out = run(mapper, twist(v=(0, 0.01, 0)), RigidTransform(I3, [0.2, 0, 0]), ORIGIN, context)
    np.testing.assert_allclose(out["w"], [0, 0, 0.05], atol=1e-15)


@pytest.mark.parametrize("tip_x", [0.0, 0.005, -0.05])
def test_min_lever_clamps(tip_x):
    # Tip at, just past, or behind the RCM: l = max(-s, min_lever) = 0.02;
    # v_in = (0, 0.01, 0) -> w_z = 0.01/0.02 = 0.5 (finite).
    mapper = make_mapper(min_lever=0.02)
    out = run(mapper, twist(v=(0, 0.01, 0)), RigidTransform(I3, [tip_x, 0, 0]), ORIGIN)
    assert np.isfinite(out["w"]).all()
    np.testing.assert_allclose(out["w"], [0, 0, 0.5], atol=1e-15)


def test_map_twist_directly():
    # R_CF = I, l = 0.1, Delta_F = (0, 0.001, -0.002), alpha_t = 0.5, alpha_r = 2, R_C_in = I, k = 10:
    # v_C = 0.5 (0.02, 0.01, 0) = (0.01, 0.005, 0); w_C = 2 (0.1, 0.2, 0) = (0.2, 0.4, 0)
    # w_F = (0.2, -0/0.1, 0.005/0.1) = (0.2, 0, 0.05); v_F = (0.01, 10*0.001, 10*(-0.002))
    V = map_twist(twist(w=(0.1, 0.2, 0), v=(0.02, 0.01, 0)), np.eye(3), 0.1,
                  np.array([0.0, 0.001, -0.002]), 0.5, 2.0, np.eye(3), 10.0)
    np.testing.assert_allclose(V, [0.2, 0, 0.05, 0.01, 0.01, -0.02], atol=1e-15)


# ----------------------------------------------------------------- the initialization latch
def test_first_engage_latches_rcm_behind_the_tip():
    rng = np.random.default_rng(7)
    R_WF = RotationMatrix(RollPitchYaw(rng.uniform(-np.pi, np.pi, 3)))
    p_WF = rng.uniform(-0.5, 0.5, 3)
    mapper = make_mapper(rcm_distance=0.13, k=20.0)
    context = mapper.CreateDefaultContext()
    mapper.GetInputPort("X_WF").FixValue(context, RigidTransform(R_WF, p_WF))
    mapper.GetInputPort("V_in").FixValue(context, np.zeros(6))
    # Not engaged yet: nothing latched, and the twist is zero whatever the hand does.
    mapper.GetInputPort("enabled").FixValue(context, np.array([0.0]))
    context.SetDiscreteState(mapper.EvalUniquePeriodicDiscreteUpdate(context))
    np.testing.assert_array_equal(mapper.nominal_rcm(context), np.zeros(3))
    mapper.GetInputPort("enabled").FixValue(context, np.array([1.0]))
    mapper.GetInputPort("V_in").FixValue(context, np.array([0, 0, 0, 0, 0.01, 0.0]))
    np.testing.assert_array_equal(mapper.GetOutputPort("V_WC_C").Eval(context), np.zeros(6))
    mapper.GetInputPort("V_in").FixValue(context, np.zeros(6))
    context.SetDiscreteState(mapper.EvalUniquePeriodicDiscreteUpdate(context))   # first engage
    expected = p_WF - 0.13 * R_WF.matrix()[:, 0]
    np.testing.assert_allclose(mapper.nominal_rcm(context), expected, atol=1e-15)
    np.testing.assert_allclose(mapper.GetOutputPort("p_W_rcm").Eval(context), expected, atol=1e-15)
    # Right after latching the tool is on its constraint: no error, C at the RCM, no drift.
    assert mapper.GetOutputPort("rcm_error").Eval(context)[0] == pytest.approx(0.0, abs=1e-14)
    np.testing.assert_allclose(mapper.GetOutputPort("X_WC").Eval(context).translation(), expected,
                               atol=1e-14)
    np.testing.assert_allclose(mapper.GetOutputPort("V_WC_C").Eval(context), np.zeros(6), atol=1e-13)
    # Later engagements keep the point where it was.
    mapper.GetInputPort("X_WF").FixValue(context, RigidTransform(R_WF, p_WF + 0.01))
    context.SetDiscreteState(mapper.EvalUniquePeriodicDiscreteUpdate(context))
    np.testing.assert_allclose(mapper.nominal_rcm(context), expected, atol=1e-15)


def test_nominal_rcm_from_tip_and_set_nominal_rcm():
    mapper = make_mapper(rcm_distance=0.05)
    # Shaft along +z_W (R_WF = RotY(-90°) maps x_F to z_W), tip at (0.1, 0.2, 0.3):
    # the RCM is 0.05 behind: (0.1, 0.2, 0.25).
    R_WF = RotationMatrix.MakeYRotation(-math.pi / 2)
    np.testing.assert_allclose(R_WF.matrix()[:, 0], [0, 0, 1], atol=1e-15)
    np.testing.assert_allclose(mapper.nominal_rcm_from_tip(RigidTransform(R_WF, [0.1, 0.2, 0.3])),
                               [0.1, 0.2, 0.25], atol=1e-15)
    context = mapper.CreateDefaultContext()
    mapper.set_nominal_rcm(context, [1.0, 2.0, 3.0])
    np.testing.assert_array_equal(mapper.nominal_rcm(context), [1.0, 2.0, 3.0])


# ---------------------------------------------------------------------- random properties
def random_configuration(rng, generator):
    R_WF = UniformlyRandomRotationMatrix(generator)
    R_WC = RotationMatrix(RollPitchYaw(rng.uniform(-np.pi, np.pi, 3)))
    R_C_in = UniformlyRandomRotationMatrix(generator)
    p_WF = rng.uniform(-1.0, 1.0, 3)
    lever = rng.uniform(0.02, 0.2)
    p_W_rcm = p_WF - lever * R_WF.matrix()[:, 0]            # exactly on the shaft
    V_in = np.concatenate([rng.normal(0, 0.5, 3), rng.normal(0, 0.05, 3)])
    return dict(R_WF=R_WF, R_WC=R_WC, R_C_in=R_C_in, p_WF=p_WF, lever=lever, p_W_rcm=p_W_rcm,
                V_in=V_in, alpha_t=rng.uniform(0.05, 2.0), alpha_r=rng.uniform(0.05, 2.0),
                k=rng.uniform(0.0, 50.0))


def random_cases(n=200, seed=20240607):
    rng = np.random.default_rng(seed)
    generator = RandomGenerator(seed)
    for _ in range(n):
        c = random_configuration(rng, generator)
        mapper = make_mapper(alpha_t=c["alpha_t"], alpha_r=c["alpha_r"], R_C_in=c["R_C_in"],
                             R_WC=c["R_WC"], rcm_distance=0.1, k=c["k"], min_lever=0.01)
        out = run(mapper, c["V_in"], RigidTransform(c["R_WF"], c["p_WF"]), c["p_W_rcm"])
        R_CW = c["R_WC"].matrix().T
        c["x_F_C"] = R_CW @ c["R_WF"].matrix()[:, 0]                     # shaft axis in C
        c["v_cmd_C"] = c["alpha_t"] * c["R_C_in"].matrix() @ c["V_in"][3:]
        c["w_cmd_C"] = c["alpha_r"] * c["R_C_in"].matrix() @ c["V_in"][:3]
        yield c, out


def test_property_geometry_outputs_on_the_constraint():
    for c, out in random_cases():
        np.testing.assert_allclose(out["X_WC"].translation(), c["p_W_rcm"], atol=1e-12)
        np.testing.assert_allclose(out["X_WC"].rotation().matrix(), c["R_WC"].matrix(), atol=1e-15)
        assert out["rcm_error"] == pytest.approx(0.0, abs=1e-12)


def test_property_rcm_point_does_not_move_laterally():
    # (a) The linear part is the velocity of the tool point at the RCM: along the shaft only,
    # and equal to the commanded insertion.
    for c, out in random_cases():
        x = c["x_F_C"]
        insertion = float(out["v"] @ x)
        lateral = out["v"] - insertion * x
        np.testing.assert_allclose(lateral, np.zeros(3), atol=1e-12)
        assert insertion == pytest.approx(float(c["v_cmd_C"] @ x), abs=1e-12)


def test_property_pure_rotation_about_the_rcm_keeps_it_still():
    # Only the rotational part of the hand twist: the RCM point has zero velocity.
    rng = np.random.default_rng(5)
    generator = RandomGenerator(5)
    for _ in range(200):
        c = random_configuration(rng, generator)
        V_in = np.concatenate([c["V_in"][:3], np.zeros(3)])
        mapper = make_mapper(alpha_r=c["alpha_r"], R_C_in=c["R_C_in"], R_WC=c["R_WC"], k=c["k"])
        out = run(mapper, V_in, RigidTransform(c["R_WF"], c["p_WF"]), c["p_W_rcm"])
        np.testing.assert_allclose(out["v"], np.zeros(3), atol=1e-12)


def test_property_tip_velocity_is_the_commanded_velocity():
    # (b) v_tip = v_C + w_C x (p_WF - p_WC)_C equals alpha_t R_C_in v_in (in C).
    for c, out in random_cases():
        p_CF_C = c["R_WC"].matrix().T @ (c["p_WF"] - out["X_WC"].translation())
        v_tip = out["v"] + np.cross(out["w"], p_CF_C)
        np.testing.assert_allclose(v_tip, c["v_cmd_C"], atol=1e-12)


def test_property_roll_is_the_commanded_roll():
    # (c) w_C · x_F = alpha_r (R_C_in w_in) · x_F; and w_C has no other part than the roll
    # and the pivot perpendicular to the shaft that (b) pins down.
    for c, out in random_cases():
        x = c["x_F_C"]
        assert float(out["w"] @ x) == pytest.approx(float(c["w_cmd_C"] @ x), abs=1e-12)
        p_CF_C = c["R_WC"].matrix().T @ (c["p_WF"] - out["X_WC"].translation())
        lateral_v = c["v_cmd_C"] - (c["v_cmd_C"] @ x) * x
        pivot = np.cross(p_CF_C, lateral_v) / (p_CF_C @ p_CF_C)   # w_perp = r x v / |r|^2
        np.testing.assert_allclose(out["w"], (c["w_cmd_C"] @ x) * x + pivot, atol=1e-10)


def test_property_map_twist_is_frame_independent_of_the_view():
    # map_twist with R_CF = I (C = F) vs a rotated view: same motion, re-expressed.
    rng = np.random.default_rng(11)
    generator = RandomGenerator(11)
    for _ in range(50):
        R_CF = UniformlyRandomRotationMatrix(generator).matrix()
        V_in = rng.normal(size=6)
        Delta_F = np.array([0.0, *rng.normal(0, 0.001, 2)])
        R_C_in = UniformlyRandomRotationMatrix(generator).matrix()
        V_C = map_twist(V_in, R_CF, 0.1, Delta_F, 0.3, 0.7, R_C_in, 5.0)
        # Same command expressed in F directly: R_F_in = R_FC R_C_in, and R_FF = I.
        V_F = map_twist(V_in, np.eye(3), 0.1, Delta_F, 0.3, 0.7, R_CF.T @ R_C_in, 5.0)
        np.testing.assert_allclose(V_C[:3], R_CF @ V_F[:3], atol=1e-12)
        np.testing.assert_allclose(V_C[3:], R_CF @ V_F[3:], atol=1e-12)


# ------------------------------------------------------------------------- the constructor
@pytest.mark.parametrize("overrides", [
    dict(alpha_t=0.0), dict(alpha_t=-0.2), dict(alpha_t=float("nan")),
    dict(alpha_r=0.0), dict(alpha_r=-1.0),
    dict(rcm_distance=0.0), dict(rcm_distance=-0.1),
    dict(k=-1.0), dict(k=float("nan")),
    dict(min_lever=0.0), dict(min_lever=-0.01),
])
def test_constructor_rejects_bad_parameters(overrides):
    with pytest.raises(ValueError):
        make_mapper(**overrides)


def test_constructor_accepts_k_zero():
    assert make_mapper(k=0.0).k == 0.0


def test_ports():
    mapper = make_mapper()
    assert mapper.GetInputPort("V_in").size() == 6
    assert mapper.GetInputPort("enabled").size() == 1
    assert mapper.GetOutputPort("V_WC_C").size() == 6
    assert mapper.GetOutputPort("p_W_rcm").size() == 3
    assert mapper.GetOutputPort("rcm_error").size() == 1
