"""`uadt-drake franka-desk-ee` against Drake's MultibodyPlant values for the end-effector model."""

import json

import numpy as np
import pytest
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant

from uadt_drake.cli import main
from uadt_drake.apps.franka_desk_ee import tip_transform
from uadt_drake.config import MODELS_DIR
from uadt_drake.station import configure_parser


def end_effector_alone():
    """forceps_ee.sdf welded to the world at its structure's frame (= the flange), the jaw
    welded shut at its hinge, as on the robot: each body's inertia from MultibodyPlant."""
    plant = MultibodyPlant(0.0)
    parser = configure_parser(Parser(plant))
    ee = parser.AddModels(str(MODELS_DIR / "forceps" / "forceps_ee.sdf"))[0]
    jaw = parser.AddModels(str(MODELS_DIR / "forceps" / "forceps_jaw.sdf"))[0]
    plant.WeldFrames(plant.world_frame(), plant.GetBodyByName("ee_structure", ee).body_frame())
    plant.WeldFrames(plant.GetFrameByName("jaw_hinge"), plant.GetBodyByName("jaw", jaw).body_frame())
    plant.Finalize()
    return plant, plant.CreateDefaultContext(), [plant.GetBodyByName("ee_structure", ee), plant.GetBodyByName("jaw", jaw)]


def test_desk_values_match_the_multibody_plant(tmp_path):
    assert main(["franka-desk-ee", "--json", str(tmp_path / "ee.json")]) == 0
    settings = json.loads((tmp_path / "ee.json").read_text())
    plant, context, bodies = end_effector_alone()
    # Composite by hand from each body's own spatial inertia: masses, CoM, parallel axis.
    masses, coms, inertias = [], [], []
    for body in bodies:
        X_WB = plant.EvalBodyPoseInWorld(context, body)
        M_BBo_B = body.CalcSpatialInertiaInBodyFrame(context)
        masses.append(M_BBo_B.get_mass())
        coms.append(X_WB @ M_BBo_B.get_com())
        R = X_WB.rotation().matrix()
        I_Bcm_B = M_BBo_B.Shift(M_BBo_B.get_com()).CalcRotationalInertia().CopyToFullMatrix3()
        inertias.append(R @ I_Bcm_B @ R.T)
    mass = sum(masses)
    com = sum(m * c for m, c in zip(masses, coms)) / mass
    inertia = sum(I + m * (np.dot(c - com, c - com) * np.eye(3) - np.outer(c - com, c - com))
                  for m, c, I in zip(masses, coms, inertias))
    assert settings["mass_kg"] == pytest.approx(mass, rel=1e-12)
    assert 2.0 < mass < 2.2                                   # the 2.1 kg structure and the jaw
    assert settings["center_of_mass_m"] == pytest.approx(com, abs=1e-12)
    assert np.array(settings["inertia_matrix_kg_m2"]) == pytest.approx(inertia, abs=1e-12)
    named = settings["inertia_kg_m2"]
    assert [named[k] for k in ("Ixx", "Iyy", "Izz", "Ixy", "Ixz", "Iyz")] == pytest.approx(
        [inertia[0, 0], inertia[1, 1], inertia[2, 2], inertia[0, 1], inertia[0, 2], inertia[1, 2]], abs=1e-12)
    X_F_tip = plant.GetFrameByName("forceps_tip").CalcPoseInWorld(context)
    assert tip_transform(settings).GetAsMatrix4() == pytest.approx(X_F_tip.GetAsMatrix4(), abs=1e-12)
    # The shaft (tip x) points along the flange's z, 0.42 m out.
    assert X_F_tip.rotation().matrix()[:, 0] == pytest.approx([0, 0, 1], abs=1e-12)
    assert X_F_tip.translation() == pytest.approx([0, 0, 0.42], abs=1e-12)


def test_desk_command_prints_the_page(capsys):
    assert main(["franka-desk-ee"]) == 0
    out = capsys.readouterr().out
    for what in ("mass:", "centre of mass in the flange frame", "inertia about the centre of mass",
                 "flange to end-effector", "F_T_EE"):
        assert what in out
