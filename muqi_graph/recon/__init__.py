"""Reconstruction: beams + trajectory -> the surveyor's cloud, mesh, plan and exports.

Entry points: :func:`reconstruct` (placed beams), :func:`reconstruct_scans` (scans + trajectory,
chunked), :func:`write_outputs` (run folder files), :func:`export_run` (``muqi export``).
Settings: :class:`ReconConfig`. The names are loaded on first use, so that the configuration
(which nests ``ReconConfig``) can import ``muqi_graph.recon.settings`` without the heavy modules.
"""

from __future__ import annotations

from importlib import import_module
from typing import Any

_WHERE = {
    "FORMATS": "outputs",
    "export_run": "outputs",
    "write_outputs": "outputs",
    "ReconResult": "pipeline",
    "reconstruct": "pipeline",
    "reconstruct_scans": "pipeline",
    "ReconConfig": "settings",
}

__all__ = sorted(_WHERE)


def __getattr__(name: str) -> Any:
    if name in _WHERE:
        return getattr(import_module(f"muqi_graph.recon.{_WHERE[name]}"), name)
    raise AttributeError(f"module 'muqi_graph.recon' has no attribute {name!r}")
