"""Exception types of nec-casadi.

Every error a user can cause derives from :class:`NecError`; the CLI turns it
into a one-line message on stderr and exit status 2.
"""

from __future__ import annotations


class NecError(Exception):
    """Base class of all errors raised for bad input or degenerate data."""


class InputError(NecError, ValueError):
    """Malformed input: unreadable file, bad JSON, wrong shapes, NaN values."""


class CalibrationError(InputError):
    """A camera matrix K that is singular or not upper triangular."""


class DegenerateGeometryError(NecError):
    """Data that cannot define the quantity asked for (pure rotation, zero baseline)."""


class SolverError(NecError):
    """A solver that could not be run at all (not a failure to converge: that is a status)."""
