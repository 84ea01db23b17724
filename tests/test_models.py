"""Tests for the Drake model files in models/ (found relative to this file, not the package)."""

from pathlib import Path

import numpy as np
import pytest
from pydrake.multibody.parsing import LoadModelDirectives, Parser, ProcessModelDirectives
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph, MultibodyPlant
from pydrake.multibody.tree import RevoluteJoint
from pydrake.systems.framework import DiagramBuilder

MODELS = Path(__file__).resolve().parent.parent / "models"
PANDA_JOINTS = [f"panda_joint{i}" for i in range(1, 8)]
POLYPS = [f"polyp_{i}" for i in range(1, 7)]

# Franka's modified-DH table (Craig convention) and flange offset.
DH_A = [0.0, 0.0, 0.0, 0.0825, -0.0825, 0.0, 0.088]
DH_D = [0.333, 0.0, 0.316, 0.0, 0.384, 0.0, 0.0]
DH_ALPHA = [0.0, -np.pi / 2, np.pi / 2, np.pi / 2, -np.pi / 2, np.pi / 2, np.pi / 2]
D_FLANGE = 0.107

# Franka's published joint limits.
Q_MAX = [2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973]
Q_MIN = [-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973]
V_MAX = [2.175] * 4 + [2.61] * 3
TAU_MAX = [87.0] * 4 + [12.0] * 3


def _make_plant(directives_file, with_scene_graph=True):
    """Loads a directives file into a fresh plant (with a SceneGraph so visuals get registered)."""
    if with_scene_graph:
        builder = DiagramBuilder()
        plant, _ = AddMultibodyPlantSceneGraph(builder, time_step=0.0)
    else:
        plant = MultibodyPlant(time_step=0.0)
    parser = Parser(plant)
    parser.package_map().AddPackageXml(str(MODELS / "package.xml"))
    directives = LoadModelDirectives(str(MODELS / directives_file))
    ProcessModelDirectives(directives, parser)
    return plant, parser


@pytest.fixture(scope="module")
def teleop():
    plant, _ = _make_plant("teleop.dmd.yaml")
    plant.Finalize()
    return plant, plant.CreateDefaultContext()


# ---------------------------------------------------------------------------------------------
# numpy reference kinematics (independent of Drake)


def _rot_x(t):
    c, s = np.cos(t), np.sin(t)
    T = np.eye(4)
    T[1:3, 1:3] = [[c, -s], [s, c]]
    return T


def _rot_z(t):
    c, s = np.cos(t), np.sin(t)
    T = np.eye(4)
    T[0:2, 0:2] = [[c, -s], [s, c]]
    return T


def _trans(x=0.0, z=0.0):
    T = np.eye(4)
    T[0, 3] = x
    T[2, 3] = z
    return T


def _dh_chain(q):
    """Returns [T_0_1, ..., T_0_7, T_0_flange] with T_i = RotX(alpha) TransX(a) RotZ(q) TransZ(d)."""
    T = np.eye(4)
    out = []
    for a, d, alpha, qi in zip(DH_A, DH_D, DH_ALPHA, q):
        T = T @ _rot_x(alpha) @ _trans(x=a) @ _rot_z(qi) @ _trans(z=d)
        out.append(T.copy())
    out.append(T @ _trans(z=D_FLANGE))
    return out


def _rotation_angle(R1, R2):
    """Angle of R1^T R2, accurate for small angles (||R1 - R2||_F = 2 sqrt(2) sin(theta / 2))."""
    return 2.0 * np.arcsin(min(1.0, np.linalg.norm(R1 - R2) / (2.0 * np.sqrt(2.0))))


# ---------------------------------------------------------------------------------------------


def test_package_xml_resolves():
    plant = MultibodyPlant(time_step=0.0)
    parser = Parser(plant)
    parser.package_map().AddPackageXml(str(MODELS / "package.xml"))
    assert parser.package_map().Contains("uadt_drake_models")
    assert Path(parser.package_map().GetPath("uadt_drake_models")).resolve() == MODELS


def test_teleop_bodies_and_frames(teleop):
    plant, _ = teleop
    names = ["panda", "forceps_ee", "laryngoscope", "vocal_fold_phantom"]
    inst = {n: plant.GetModelInstanceByName(n) for n in names}
    assert not plant.HasModelInstanceNamed("forceps_jaw")  # the lead adds it in code
    for i in range(8):
        assert plant.HasBodyNamed(f"panda_link{i}", inst["panda"])
    assert plant.HasBodyNamed("ee_structure", inst["forceps_ee"])
    for f in ["forceps_tip", "jaw_hinge"]:
        assert plant.HasFrameNamed(f, inst["forceps_ee"])
    for f in ["entrance", "distal_end"]:
        assert plant.HasFrameNamed(f, inst["laryngoscope"])
    for f in ["surface"] + POLYPS:
        assert plant.HasFrameNamed(f, inst["vocal_fold_phantom"])
    # Only the arm moves: 7 dofs, 7 actuators (from the URDF transmissions).
    assert plant.num_positions() == 7
    assert plant.num_actuators() == 7
    # Laryngoscope and phantom are welded to the world.
    for n in ["laryngoscope", "vocal_fold_phantom"]:
        for b in plant.GetBodyIndices(inst[n]):
            assert plant.IsAnchored(plant.get_body(b))


def test_ee_mass(teleop):
    plant, context = teleop
    inst = plant.GetModelInstanceByName("forceps_ee")
    mass = sum(plant.get_body(b).get_mass(context) for b in plant.GetBodyIndices(inst))
    assert mass == pytest.approx(2.1, rel=0.01)
    ee = plant.GetBodyByName("ee_structure", inst)
    p_com = ee.CalcCenterOfMassInBodyFrame(context)
    assert 0.05 < p_com[2] < 0.13
    # Rotational inertia must be physically valid.
    assert ee.CalcSpatialInertiaInBodyFrame(context).IsPhysicallyValid()


def test_ee_frames(teleop):
    plant, context = teleop
    ee = plant.GetBodyByName("ee_structure").body_frame()
    flange = plant.GetFrameByName("panda_link8")
    X_FlE = plant.CalcRelativeTransform(context, flange, ee)
    assert X_FlE.IsNearlyIdentity(1e-12)
    R_EF_expected = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])
    for name, z in [("forceps_tip", 0.42), ("jaw_hinge", 0.412)]:
        X_EF = plant.CalcRelativeTransform(context, ee, plant.GetFrameByName(name))
        np.testing.assert_allclose(X_EF.translation(), [0.0, 0.0, z], atol=1e-12)
        np.testing.assert_allclose(X_EF.rotation().matrix(), R_EF_expected, atol=1e-12)


def test_polyps_reachable_through_laryngoscope(teleop):
    plant, context = teleop
    entrance = plant.GetFrameByName("entrance")
    X_WL = entrance.CalcPoseInWorld(context)
    # Laryngoscope axis points down into the patient, 73 deg below the horizontal.
    x_W = np.array(X_WL.rotation().matrix())[:, 0]
    t = np.radians(73.0)
    np.testing.assert_allclose(x_W, [np.cos(t), 0.0, -np.sin(t)], atol=1e-12)
    np.testing.assert_allclose(X_WL.translation(), [0.55, 0.0, 0.35], atol=1e-12)
    X_LD = plant.CalcRelativeTransform(context, entrance, plant.GetFrameByName("distal_end"))
    np.testing.assert_allclose(X_LD.translation(), [0.12, 0.0, 0.0], atol=1e-12)
    for name in POLYPS:
        p_LP = plant.CalcRelativeTransform(context, entrance, plant.GetFrameByName(name)).translation()
        assert np.hypot(p_LP[1], p_LP[2]) < 0.007, name
        assert p_LP[0] > 0.12, name
    # Distinct protrusions.
    pts = [plant.GetFrameByName(n).CalcPoseInWorld(context).translation() for n in POLYPS]
    for i in range(6):
        for j in range(i + 1, 6):
            assert np.linalg.norm(pts[i] - pts[j]) > 0.002


def test_panda_fk_matches_modified_dh(teleop):
    plant, context = teleop
    context = context.Clone()
    rng = np.random.default_rng(20240611)
    base = plant.GetFrameByName("panda_link0")
    frames = [plant.GetFrameByName(f"panda_link{i}") for i in range(1, 9)]
    joints = [plant.GetJointByName(n) for n in PANDA_JOINTS]
    for _ in range(20):
        q = rng.uniform(Q_MIN, Q_MAX)
        for joint, qi in zip(joints, q):
            joint.set_angle(context, qi)
        for frame, T in zip(frames, _dh_chain(q)):
            X = plant.CalcRelativeTransform(context, base, frame)
            assert np.linalg.norm(X.translation() - T[:3, 3]) < 1e-9, frame.name()
            assert _rotation_angle(X.rotation().matrix(), T[:3, :3]) < 1e-9, frame.name()


def test_panda_joint_limits(teleop):
    plant, _ = teleop
    joints = [plant.GetJointByName(n) for n in PANDA_JOINTS]
    for joint in joints:
        assert isinstance(joint, RevoluteJoint)
        np.testing.assert_array_equal(joint.revolute_axis(), [0.0, 0.0, 1.0])
    lo = [j.position_lower_limits()[0] for j in joints]
    hi = [j.position_upper_limits()[0] for j in joints]
    v_lo = [j.velocity_lower_limits()[0] for j in joints]
    v_hi = [j.velocity_upper_limits()[0] for j in joints]
    np.testing.assert_allclose(lo, Q_MIN, rtol=0, atol=1e-12)
    np.testing.assert_allclose(hi, Q_MAX, rtol=0, atol=1e-12)
    np.testing.assert_allclose(v_hi, V_MAX, rtol=0, atol=1e-12)
    np.testing.assert_allclose(v_lo, -np.array(V_MAX), rtol=0, atol=1e-12)
    effort = {}
    for a in plant.GetJointActuatorIndices():
        act = plant.get_joint_actuator(a)
        effort[act.joint().name()] = act.effort_limit()
    np.testing.assert_allclose([effort[n] for n in PANDA_JOINTS], TAU_MAX, rtol=0, atol=1e-12)


def test_controller_directives():
    plant, _ = _make_plant("controller.dmd.yaml")
    plant.Finalize()
    assert plant.num_positions() == 7
    assert plant.HasFrameNamed("forceps_tip")
    assert plant.HasFrameNamed("jaw_hinge")
    assert not plant.HasModelInstanceNamed("laryngoscope")
    assert not plant.HasModelInstanceNamed("vocal_fold_phantom")


def test_jaw_model_attaches_to_hinge():
    """Adds the jaw the way the application does: revolute joint `jaw` about z of jaw_hinge."""
    plant, parser = _make_plant("controller.dmd.yaml")
    (jaw_inst,) = parser.AddModels(str(MODELS / "forceps" / "forceps_jaw.sdf"))
    jaw_body = plant.GetBodyByName("jaw", jaw_inst)
    assert jaw_body.default_mass() == pytest.approx(0.005)
    joint = plant.AddJoint(
        RevoluteJoint(
            "jaw",
            plant.GetFrameByName("jaw_hinge"),
            jaw_body.body_frame(),
            [0.0, 0.0, 1.0],
            0.0,
            0.35,
        )
    )
    plant.Finalize()
    assert plant.num_positions() == 8
    context = plant.CreateDefaultContext()
    tip = plant.GetFrameByName("forceps_tip")
    # Closed jaw: its far end (8 mm along x of the hinge) is at the forceps tip.
    joint.set_angle(context, 0.0)
    p_TJ = plant.CalcPointsPositions(context, jaw_body.body_frame(), [0.008, 0.0, 0.0], tip)
    np.testing.assert_allclose(p_TJ.ravel(), [0.0, 0.0, 0.0], atol=1e-12)
    # Opening turns the jaw toward +y_F (= x_E, away from the fixed lower jaw).
    joint.set_angle(context, 0.35)
    p_TJ = plant.CalcPointsPositions(context, jaw_body.body_frame(), [0.008, 0.0, 0.0], tip)
    assert p_TJ[1, 0] > 0.0
    assert jaw_body.CalcSpatialInertiaInBodyFrame(context).IsPhysicallyValid()
