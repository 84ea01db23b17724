"""Pure functions, no Systems and nothing of the package above them: spatial helpers
(spatial.py), differential IK's limits and its solve (diff_ik.py), the passivity observer and
controller of the haptic feedback (passivity.py), the laryngoscope rim's fit (rim_fit.py)."""
