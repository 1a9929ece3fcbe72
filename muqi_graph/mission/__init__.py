"""Missions: a robot (simulated or real) driven by the online side, recorded into a bag.

The only layer that joins ``sim`` or ``drivers`` with ``frontend``.
"""
