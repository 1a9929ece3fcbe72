"""2D particle-filter SLAM (Rao-Blackwellized, gmapping-style) for CARMEN logs.

Entry points: :func:`muqi_graph.frontend.pf.run.run_slam2d` (log -> trajectory, map, summary),
:class:`~muqi_graph.frontend.pf.filter.ParticleFilter`,
:class:`~muqi_graph.frontend.pf.settings.PFConfig`.
"""

from muqi_graph.frontend.pf.settings import PFConfig

__all__ = ["PFConfig"]
