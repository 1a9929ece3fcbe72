"""muqi_graph: survey-grade 3D mapping of underground mines by a small robot."""

from muqi_graph._numba_cache import configure as _configure_numba_cache

__version__ = "0.1.0"

_configure_numba_cache()
