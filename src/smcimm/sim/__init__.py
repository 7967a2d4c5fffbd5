"""Simulation: the scenario, the reference trajectory, the plant, the closed-loop backends, and the
controller variants a scenario can ask the generator for (:mod:`.variant_trees`)."""
