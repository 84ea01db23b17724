# Named teleoperation scenarios. Load one with `uadt-drake sim --scenario NAME`.
# Every field and its unit is documented in uadt_drake/scenario.py.

# The default: the forceps through the laryngoscope, the RCM at its entrance, replaying the
# demo session (lateral pivots, insertion, roll, jaw), with the paper's controller.
default:
  duration: 12.0
  haptic: !ScriptedHaptic
    file: sessions/demo.csv
  pedals: !ScriptedPedals {}
  mapping: &paper_mapping
    alpha_t: 0.2
    alpha_r: 0.5
    R_C_in_rpy_deg: [0.0, 0.0, 180.0]
    rcm_distance: 0.13
    k: 20.0

# The same session with the drift correction switched off (k = 0), for contrast.
no_drift_correction:
  duration: 12.0
  haptic: !ScriptedHaptic
    file: sessions/demo.csv
  pedals: !ScriptedPedals {}
  mapping:
    <<: *paper_mapping
    k: 0.0

# The haptic device still and the pedals released: nothing may move.
idle:
  duration: 2.0
  haptic: !ZeroHaptic {}
  pedals: !ConstantPedals
    pressed: false
