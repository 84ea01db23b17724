"""One LeafSystem per block of the teleoperation pipeline (the paper's Fig. 2) and the
supervisors around it (pedal gate, lumen fixture, view corridor, safety event log); each takes
its configuration section from uadt_drake.config."""
