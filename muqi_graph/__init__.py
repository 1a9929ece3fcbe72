"""muqi_graph: survey-grade 3D mapping of underground mines by a small robot."""

__version__ = "0.1.0"
