"""A pybullet fleet of biased low-cost robots in diverse homes.

It implements `agent.robot.Robot` the way a real driver would, and imports nothing else of ours.
See DESIGN.md, "The simulated fleet".
"""
