"""uadt_drake: teleoperated laryngeal forceps on a Franka Panda, on Drake's systems framework.

The pipeline follows section II of the transoral teleoperation paper this project implements: an
Omega.7 twist, gated by two foot pedals, is scaled and rotated into the view (eq. 1),
mapped to a pivot about a remote center of motion at the laryngoscope entrance with a drift
correction (eqs. 2-5), shifted to the Panda's end-effector frame (eq. 6) and executed by a
differential-IK velocity controller.
"""

__version__ = "0.1.0"
