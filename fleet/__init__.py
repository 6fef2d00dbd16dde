"""Fleet: a fleet of low-cost home robots that collects grasps and learns from them.

Importing `fleet` is cheap on purpose: agents import `fleet.protocol` alone, and must not pull in
the coordinator, SQLAlchemy or the learner.
"""

__version__ = "0.1.0"
