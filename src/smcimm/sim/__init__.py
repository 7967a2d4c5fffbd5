"""Simulation: the scenario, the reference trajectory, the plant and the closed-loop backends."""
