"""Exception hierarchy of muqi_graph and the one table of the ``muqi`` command's exit codes.

Every error the package raises on purpose is a :class:`MuqiError`. The CLI maps each subclass to a
one-line message and its ``exit_code``; the core never prints or exits. No code has two meanings.
"""

from __future__ import annotations

from enum import IntEnum


class ExitCode(IntEnum):
    """Exit codes of the ``muqi`` command (documented in the README)."""

    OK = 0
    # the work could not be done on this data (EstimationError, or another MuqiError)
    ESTIMATION = 1
    USAGE = 2  # click: an unknown option or a bad argument
    INPUT = 3  # a file, bag, world or route is missing, unreadable or malformed
    OUTPUT = 4  # an output cannot be written
    DEVICE = 5  # hardware cannot be opened, reports a fault, or stopped answering
    CONFIG = 6  # a configuration file or value is invalid
    BAG_NOT_READY = 7  # `muqi bag info`: the bag cannot be processed as it is
    INTERNAL = 70  # a bug (EX_SOFTWARE); --debug shows the traceback
    INTERRUPTED = 130  # Ctrl-C


class MuqiError(Exception):
    """Root of all expected errors: bad input, bad configuration, unreadable files."""

    exit_code: int = ExitCode.ESTIMATION


class EstimationError(MuqiError):
    """The data cannot give the result asked for (too few sweeps, a degenerate fit, no overlap)."""

    exit_code = ExitCode.ESTIMATION


class ConfigError(MuqiError):
    """A configuration file or value is invalid."""

    exit_code = ExitCode.CONFIG


class InputError(MuqiError):
    """An input file is missing, unreadable or malformed, or an argument names impossible data."""

    exit_code = ExitCode.INPUT


class WorldError(InputError):
    """A world mesh cannot be used for simulation (missing, empty, not a mesh, not closed)."""


class RouteError(InputError):
    """A route file is malformed or describes an impossible route."""


class BagError(InputError):
    """A bag cannot be opened, is truncated, or lacks what is needed."""


class OutputError(MuqiError):
    """An output cannot be written (exists without --force, disk full, not a folder)."""

    exit_code = ExitCode.OUTPUT


class DeviceError(MuqiError):
    """A device cannot be opened, reports a fault, or stopped answering."""

    exit_code = ExitCode.DEVICE
