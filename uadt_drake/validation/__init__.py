"""The checks of the whole system in closed loop: the fault-injection rigs (faults.py), the
benchmarks (bench.py; console_bench.py with its headless-Chromium harness browser.py), the
stability study (stability.py) and the feedback-delay experiment (feedback_delay.py). They
import the layers below them, never uadt_drake.apps or uadt_drake.cli (the benchmark of
``run`` against ``panda-sim-driver`` starts them as processes)."""
