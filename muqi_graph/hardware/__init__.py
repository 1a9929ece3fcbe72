"""The robot as every layer sees it: its settings, the nodding schedule, the readings it delivers.

Below the simulator and the drivers, so that both implement :mod:`muqi_graph.hardware.interface`
without importing each other or the online side.
"""
