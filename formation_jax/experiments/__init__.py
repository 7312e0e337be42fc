"""Experiments built on the pure core: Monte Carlo batches, gain sensitivities, stiffness."""
