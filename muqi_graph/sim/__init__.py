"""The simulator: built-in worlds, the Kobuki base, the RPLidar, the nodding mount, faults."""
