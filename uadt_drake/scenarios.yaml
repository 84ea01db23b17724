# Named teleoperation scenarios. Load one with `uadt-drake sim --scenario NAME`.
# Every field, its unit and its range is documented where it is declared: the sections
# (mapping, robot, gripper, safety, ...) in uadt_drake/config/scenario.py, the device configs
# (!ScriptedHaptic, !LcmPanda, !Epos4Gripper, ...) in uadt_drake/config/devices.py.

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

# The hardware path on one machine, without hardware: run `uadt-drake panda-sim-driver` in
# one terminal, then `uadt-drake run --scenario sim_driver --duration 12` in another.
sim_driver:
  duration: 12.0
  haptic: !ScriptedHaptic
    file: sessions/demo.csv
  pedals: !ScriptedPedals {}
  panda: !LcmPanda {}
  mapping: *paper_mapping

# The patient side of the paper's set-up: the Panda through drake-franka-driver, the
# surgeon's Omega.7 and pedals over LCM from `uadt-drake surgeon-bridge`, the jaw on an
# EPOS4 at CAN node 1. Multicast stays on this host (ttl=0) until lcm_buses says otherwise.
hardware:
  haptic: !LcmHaptic {frozen_timeout: 0.25}   # the Omega.7's twist never repeats exactly while it moves
  pedals: !LcmPedals {}
  panda: !LcmPanda {}
  gripper_drive: !Epos4Gripper
    interface: socketcan
    channel: can0
    node_id: 1
  mapping: *paper_mapping
  # Force feedback to the surgeon-side bridge (uadt.lcmt_haptic_feedback on UADT_HAPTIC_FEEDBACK).
  feedback: {}

# Everything on the patient-side machine: the Omega.7 by USB, the pedals' Arduino by serial.
hardware_local:
  haptic: !Omega7 {}
  pedals: !SerialPedals
    port: /dev/ttyUSB0
  panda: !LcmPanda {}
  gripper_drive: !Epos4Gripper {}
  mapping: *paper_mapping

# The surgeon's side in a web browser: `uadt-drake sim --interactive` serves a console with
# the keyboard, a gamepad and a hold-to-enable pedal control, in real time until stopped.
# The browser posts every 50 ms rather than at the Omega.7's 1 kHz, and a loaded machine
# delays posts by up to about 0.5 s (measured with `uadt-drake bench --console`), so the
# watchdogs on it are wider than the hardware's. A page that lets go, hides or closes
# says so at once; these only catch a page that goes silent (a lost connection, a hang).
# The arm is kinematic (!KinematicPanda: the joints are the integral of the velocity
# command, no dynamics, no contact), so the console keeps up with real time on a loaded
# machine; `--scenario-text '{panda: !SimPanda {}}'` runs it on the dynamic arm.
interactive:
  duration: 3600.0
  haptic: !BrowserHaptic {}
  pedals: !BrowserPedals {}
  panda: !KinematicPanda {}
  mapping: *paper_mapping
  # The feedback the Omega.7 would render, shown as an arrow at the tip and a bar (and a
  # gamepad's rumble).
  feedback: {}
  safety:
    haptic_timeout: 1.0
    pedal_timeout: 1.0
  # A CFS weight, not SCHED_FIFO: the surgeon's input is a browser on this machine, and a
  # SCHED_FIFO simulation starves it (measured with `bench --console --load 2`: 1.00x real
  # time, but posts 1.2-2.2 s late and the gate engaged 19-47 % of the time the pedals were
  # held). At nice -15 the simulation outweighs an ordinary process 28 to 1 and the browser
  # keeps its share (uadt_drake/realtime.py). Measured beside two CPU-bound processes and the
  # headless browser, 2026-12-21: nice -10 kept 0.84-1.00x real time over the run (five
  # runs), nice -15 1.00x in five, posts as prompt (median 14-29 ms either way).
  realtime:
    scheduler: nice
    nice: -15

# The browser console with the view corridor on: the shaft is kept out of the exoscope's line
# of sight (drawn as a translucent cone in the scene).
interactive_corridor:
  duration: 3600.0
  haptic: !BrowserHaptic {}
  pedals: !BrowserPedals {}
  panda: !KinematicPanda {}
  mapping: *paper_mapping
  feedback: {}
  view_corridor: {}
  safety:
    haptic_timeout: 1.0
    pedal_timeout: 1.0
  # A CFS weight, not SCHED_FIFO: the surgeon's input is a browser on this machine, and a
  # SCHED_FIFO simulation starves it (measured with `bench --console --load 2`: 1.00x real
  # time, but posts 1.2-2.2 s late and the gate engaged 19-47 % of the time the pedals were
  # held). At nice -15 the simulation outweighs an ordinary process 28 to 1 and the browser
  # keeps its share (uadt_drake/realtime.py). Measured beside two CPU-bound processes and the
  # headless browser, 2026-12-21: nice -10 kept 0.84-1.00x real time over the run (five
  # runs), nice -15 1.00x in five, posts as prompt (median 14-29 ms either way).
  realtime:
    scheduler: nice
    nice: -15
