"""Experiments that reproduce the paper's tables in the simulated fleet."""
