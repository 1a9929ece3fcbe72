"""Byte-faithful emulators of the RPLidar A2 and the Kobuki on pseudo-terminals, driven by the
simulator (world, robot motion, tilt), with fault injection. Test fixtures and ``muqi emulate``."""
