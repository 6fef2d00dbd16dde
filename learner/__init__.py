"""Robust-Grasp (the paper's section 3): grasp network, robot-aware noise network, marginalization.

Usable alone on a folder of episodes: it imports nothing of the rest of the project and knows
nothing of Zenoh or SQL.
"""
