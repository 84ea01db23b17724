"""Tests for EeTwistTransform / shift_twist_to_ee: equation (6), the twist about {C} as E's twist."""

import math

import numpy as np
from pydrake.common import RandomGenerator
from pydrake.math import RigidTransform, RotationMatrix, UniformlyRandomRotationMatrix
from pydrake.multibody.math import SpatialVelocity

from uadt_drake.systems.ee_twist_transform import EeTwistTransform, shift_twist_to_ee


def evaluate_system(V_WC_C, X_WC, X_WE):
    system = EeTwistTransform()
    context = system.CreateDefaultContext()
    system.GetInputPort("V_WC_C").FixValue(context, np.asarray(V_WC_C, float))
    system.GetInputPort("X_WC").FixValue(context, X_WC)
    system.GetInputPort("X_WE").FixValue(context, X_WE)
    return np.array(system.GetOutputPort("V_WE_E").Eval(context))


def test_ports():
    system = EeTwistTransform()
    assert system.GetInputPort("V_WC_C").size() == 6
    assert system.GetOutputPort("V_WE_E").size() == 6


def test_hand_computed_same_orientation():
    # C at the origin, E at (0, 0, 0.3), both aligned with W.
    # w = (0.1, 0, 0), v_C = (0, 0, 0.02) (insertion along z, say).
    # t = p_EC_E = (0, 0, -0.3); v_E = v_C + t x w = (0, 0, 0.02) + (0, 0, -0.3) x (0.1, 0, 0)
    #   (0, 0, -0.3) x (0.1, 0, 0) = (0*0 - (-0.3)*0, (-0.3)*0.1 - 0*0, 0*0 - 0*0.1) = (0, -0.03, 0)
    # -> V_WE_E = [0.1, 0, 0, 0, -0.03, 0.02]. (Rigid motion check: w x p_CE = (0.1,0,0) x (0,0,0.3)
    #    = (0, -0.03, 0).)
    V = shift_twist_to_ee(np.array([0.1, 0, 0, 0, 0, 0.02]), RigidTransform(),
                          RigidTransform([0, 0, 0.3]))
    np.testing.assert_allclose(V, [0.1, 0, 0, 0, -0.03, 0.02], atol=1e-15)


def test_hand_computed_rotated_end_effector():
    # As above but R_WE = RotZ(90°), so R_EW = RotZ(-90°): x_W -> -y_E, y_W -> x_E, z_W -> z_E.
    # In W: w = (0.1, 0, 0), v_E = (0, -0.03, 0.02). In E: w = (0, -0.1, 0), v = (-0.03, 0, 0.02).
    X_WE = RigidTransform(RotationMatrix.MakeZRotation(math.pi / 2), [0, 0, 0.3])
    V = shift_twist_to_ee(np.array([0.1, 0, 0, 0, 0, 0.02]), RigidTransform(), X_WE)
    np.testing.assert_allclose(V, [0, -0.1, 0, -0.03, 0, 0.02], atol=1e-15)


def test_hand_computed_rotated_view_frame():
    # R_WC = RotX(90°): y_C -> z_W, z_C -> -y_W. C at (1, 0, 0), E at (1, 0, 0.2), R_WE = I.
    # w_C = (0, 0, 0.5) (about z_C) -> in W: (0, -0.5, 0).  v_C = (0, 0.1, 0) -> in W (0, 0, 0.1).
    # p_CE_W = (0, 0, 0.2); v_E = v_C + w x p_CE = (0, 0, 0.1) + (0, -0.5, 0) x (0, 0, 0.2)
    #   (0, -0.5, 0) x (0, 0, 0.2) = (-0.5*0.2 - 0*0, 0*0 - 0*0.2, 0) = (-0.1, 0, 0)
    # -> V_WE_E = [0, -0.5, 0, -0.1, 0, 0.1].
    X_WC = RigidTransform(RotationMatrix.MakeXRotation(math.pi / 2), [1, 0, 0])
    X_WE = RigidTransform([1, 0, 0.2])
    V = shift_twist_to_ee(np.array([0, 0, 0.5, 0, 0.1, 0]), X_WC, X_WE)
    np.testing.assert_allclose(V, [0, -0.5, 0, -0.1, 0, 0.1], atol=1e-15)


def test_coincident_frames_are_identity():
    rng = np.random.default_rng(2)
    V = rng.normal(size=6)
    X = RigidTransform(RotationMatrix.MakeYRotation(0.3), [0.2, -0.1, 0.4])
    np.testing.assert_allclose(shift_twist_to_ee(V, X, X), V, atol=1e-15)


def random_frames(n, seed):
    rng = np.random.default_rng(seed)
    generator = RandomGenerator(seed)
    for _ in range(n):
        X_WC = RigidTransform(UniformlyRandomRotationMatrix(generator), rng.uniform(-1, 1, 3))
        X_WE = RigidTransform(UniformlyRandomRotationMatrix(generator), rng.uniform(-1, 1, 3))
        yield rng, X_WC, X_WE


def test_property_matches_drake_spatial_velocity_shift():
    for rng, X_WC, X_WE in random_frames(200, 31):
        V_WC_C = rng.normal(size=6)
        R_WC = X_WC.rotation()
        V_WC_W = SpatialVelocity(w=R_WC @ V_WC_C[:3], v=R_WC @ V_WC_C[3:])
        p_CE_W = X_WE.translation() - X_WC.translation()
        V_WE_W = V_WC_W.Shift(p_CE_W)
        R_EW = X_WE.rotation().inverse()
        expected = np.concatenate([R_EW @ V_WE_W.rotational(), R_EW @ V_WE_W.translational()])
        np.testing.assert_allclose(shift_twist_to_ee(V_WC_C, X_WC, X_WE), expected, atol=1e-12)


def test_property_system_matches_function():
    for rng, X_WC, X_WE in random_frames(20, 32):
        V_WC_C = rng.normal(size=6)
        np.testing.assert_allclose(evaluate_system(V_WC_C, X_WC, X_WE),
                                   shift_twist_to_ee(V_WC_C, X_WC, X_WE), atol=1e-15)


def test_property_pure_rotation_keeps_the_rcm_point_still():
    # A pure rotation about C's origin (the RCM): E's twist, shifted back from E to C,
    # has zero linear velocity at C.
    for rng, X_WC, X_WE in random_frames(200, 33):
        V_WC_C = np.concatenate([rng.normal(size=3), np.zeros(3)])
        V_WE_E = shift_twist_to_ee(V_WC_C, X_WC, X_WE)
        R_WE = X_WE.rotation()
        V_WE_W = SpatialVelocity(w=R_WE @ V_WE_E[:3], v=R_WE @ V_WE_E[3:])
        V_at_C = V_WE_W.Shift(X_WC.translation() - X_WE.translation())
        np.testing.assert_allclose(V_at_C.translational(), np.zeros(3), atol=1e-12)
        # And the angular velocity is the commanded one, re-expressed.
        np.testing.assert_allclose(V_at_C.rotational(), X_WC.rotation() @ V_WC_C[:3], atol=1e-12)


def test_property_linear_in_the_twist():
    for rng, X_WC, X_WE in random_frames(20, 34):
        a, b = rng.normal(size=6), rng.normal(size=6)
        np.testing.assert_allclose(shift_twist_to_ee(2 * a - 3 * b, X_WC, X_WE),
                                   2 * shift_twist_to_ee(a, X_WC, X_WE)
                                   - 3 * shift_twist_to_ee(b, X_WC, X_WE), atol=1e-12)


def test_property_scalar_code_matches_drake():
    from uadt_drake.systems.ee_twist_transform import shift_twist_to_ee_drake
    for rng, X_WC, X_WE in random_frames(50, 35):
        V_WC_C = rng.normal(size=6)
        np.testing.assert_allclose(shift_twist_to_ee(V_WC_C, X_WC, X_WE),
                                   shift_twist_to_ee_drake(V_WC_C, X_WC, X_WE), rtol=0, atol=1e-13)
