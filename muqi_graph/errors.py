"""Exception hierarchy of muqi_graph.

Every error the package raises on purpose is a :class:`MuqiError`. The CLI maps each subclass to a
one-line message and an exit code (see ``exit_code``); the core never prints or exits.
"""

from __future__ import annotations


class MuqiError(Exception):
    """Root of all expected errors: bad input, bad configuration, unreadable files."""

    exit_code: int = 1


class ConfigError(MuqiError):
    """A configuration file or value is invalid (exit code 2)."""

    exit_code = 2


class InputError(MuqiError):
    """An input file is missing, unreadable or malformed (exit code 3)."""

    exit_code = 3


class WorldError(InputError):
    """A world mesh cannot be used for simulation (missing, empty, not a mesh, not closed)."""


class RouteError(InputError):
    """A route file is malformed or describes an impossible route."""


class BagError(InputError):
    """A bag cannot be opened, is truncated, or lacks what is needed."""


class OutputError(MuqiError):
    """An output cannot be written (exists without --force, disk full, not a folder) (exit code 4)."""

    exit_code = 4
