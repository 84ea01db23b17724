"""Experiments of the paper's section III, run in simulation."""
