"""Facts of the set-up that several parts of the package use, each stated once."""

FORCEPS_SHAFT_LENGTH = 0.22
"""The forceps shaft's length from the tip (m): the RCM must lie on it. The end-effector
model (models/forceps/forceps_ee.sdf) runs the shaft from z = 0.20 m to the tip at z = 0.42 m;
tests/test_config.py checks the two agree."""

PAPER_TORQUE_LIMIT = 0.5
"""The paper's torque limit for the forceps jaw (N·m): the maxon motor's maximum output torque
(section II-A), the bound of both ``gripper.max_motor_torque`` and
``gripper.max_output_torque``."""
