"""A pybullet fleet of biased low-cost robots in diverse homes.

It implements `agent.robot.Robot` the way a real driver would, and imports nothing else of ours.
What it simulates, and how a bias in metres shows in the image: the README, "Operating a fleet".
"""
