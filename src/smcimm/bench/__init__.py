"""Benchmarks of the closed loop, the Monte Carlo job and the sweep, side by side in one run."""
