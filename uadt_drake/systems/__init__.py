"""One LeafSystem per block of the teleoperation pipeline (the paper's Fig. 2)."""
