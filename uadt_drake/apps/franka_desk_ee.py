"""`uadt-drake franka-desk-ee`: the forceps end-effector as Franka Desk's end-effector page asks
for it, computed from the model with Drake's MultibodyPlant.

Franka Desk (Settings > End-Effector) takes the end-effector's mass (kg), its centre of mass
and its inertia tensor about the centre of mass, both in the flange frame F (m, kg·m²), and
the flange-to-end-effector transform F_T_EE; libfranka's ``Robot::setLoad`` / ``setEE`` take
the same values (the transform as a column-major 4x4). The robot uses them for gravity
compensation, collision detection and Cartesian commands; wrong values make a hand-guided
arm drift and a velocity-controlled arm trip its reflexes.

Here the end-effector is everything outboard of the flange ``panda_link8``: the structure of
``models/forceps/forceps_ee.sdf`` and the jaw of ``forceps_jaw.sdf`` (welded shut, as the
controller's model has it: its few grams belong to the load). The end-effector frame EE is
the forceps tip ``forceps_tip`` (x along the shaft).
"""

from __future__ import annotations

import json

import numpy as np
from pydrake.math import RigidTransform, RollPitchYaw

FLANGE_FRAME = "panda_link8"
TIP_FRAME = "forceps_tip"


def end_effector_settings(plant=None) -> dict:
    """mass, com_F, inertia about the CoM in F, and X_F_EE, from the controller's plant."""
    from uadt_drake.station import make_controller_plant

    plant = plant or make_controller_plant()
    context = plant.CreateDefaultContext()
    flange = plant.GetFrameByName(FLANGE_FRAME)
    arm = {flange.body().model_instance(), plant.world_body().model_instance()}
    outboard = [body.index() for body in (plant.get_body(i) for i in map(type(flange.body().index()),
                                                                        range(plant.num_bodies())))
                if body.model_instance() not in arm]
    M_FFo_F = plant.CalcSpatialInertia(context, flange, outboard)
    mass = M_FFo_F.get_mass()
    p_FoScm_F = M_FFo_F.get_com()
    I_Scm_F = M_FFo_F.Shift(p_FoScm_F).CalcRotationalInertia()
    X_F_EE = plant.CalcRelativeTransform(context, flange, plant.GetFrameByName(TIP_FRAME))
    I = I_Scm_F.CopyToFullMatrix3()
    return {
        "mass_kg": float(mass),
        "center_of_mass_m": [float(x) for x in p_FoScm_F],
        "inertia_kg_m2": {"Ixx": float(I[0, 0]), "Iyy": float(I[1, 1]), "Izz": float(I[2, 2]),
                          "Ixy": float(I[0, 1]), "Ixz": float(I[0, 2]), "Iyz": float(I[1, 2])},
        "inertia_matrix_kg_m2": I.tolist(),
        "flange_to_ee": {
            "translation_m": [float(x) for x in X_F_EE.translation()],
            "rotation_rpy_deg": [float(np.degrees(a)) for a in RollPitchYaw(X_F_EE.rotation()).vector()],
            "F_T_EE_column_major": [float(x) for x in X_F_EE.GetAsMatrix4().T.reshape(-1)],
        },
        "bodies": [plant.get_body(body).name() for body in outboard],
    }


def format_settings(settings: dict) -> list[str]:
    inertia = settings["inertia_kg_m2"]
    ee = settings["flange_to_ee"]
    fmt = lambda values, digits=4: "[" + ", ".join(f"{v:.{digits}f}" for v in values) + "]"
    return [
        f"Franka Desk end-effector (bodies {', '.join(settings['bodies'])}; flange frame {FLANGE_FRAME}, "
        f"end-effector frame {TIP_FRAME})",
        f"mass: {settings['mass_kg']:.4f} kg",
        f"centre of mass in the flange frame: {fmt(settings['center_of_mass_m'])} m",
        "inertia about the centre of mass, flange frame (kg·m²): "
        + ", ".join(f"{name} {value:.6g}" for name, value in inertia.items()),
        f"flange to end-effector: translation {fmt(ee['translation_m'])} m, "
        f"rotation (roll, pitch, yaw) {fmt(ee['rotation_rpy_deg'], 2)} deg",
        f"F_T_EE (column-major, for libfranka's setEE): {fmt(ee['F_T_EE_column_major'], 6)}",
    ]


def main(args) -> int:
    """``uadt-drake franka-desk-ee [--json FILE]``: prints the settings (and writes them to FILE)."""
    settings = end_effector_settings()
    for line in format_settings(settings):
        print(line)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(settings, f, indent=2)
        print(f"wrote {args.json}")
    return 0


def tip_transform(settings: dict) -> RigidTransform:
    return RigidTransform(np.array(settings["flange_to_ee"]["F_T_EE_column_major"]).reshape(4, 4).T)
