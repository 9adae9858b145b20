"""Solver statuses: the one definition shared by Python, the JSON output and the C header.

``nec_solver.h`` mirrors the Newton statuses as ``NEC_<NAME>`` with the same integer
codes (a test compares them).  ``converged_degenerate`` is assigned after Newton, by the
estimate, when the Hessian at the minimum has a flat direction; it has no C code.

References: paper Section 5 (Newton's method), the stop rules of ``solvers/newton.py``.
"""

from __future__ import annotations

from enum import Enum


class Status(str, Enum):
    """How a solve ended.  The value is the string written to JSON; ``code`` is the C code."""

    CONVERGED_DECREMENT = "converged_decrement"
    CONVERGED_STEP = "converged_step"
    MAX_ITERATIONS = "max_iterations"
    TRUST_REGION_COLLAPSED = "trust_region_collapsed"
    NON_FINITE = "non_finite"
    STALLED_ILL_CONDITIONED = "stalled_ill_conditioned"
    CONVERGED_DEGENERATE = "converged_degenerate"

    def __str__(self) -> str:
        return self.value

    @property
    def code(self) -> int | None:
        """The C status code (``NEC_<NAME>`` in nec_solver.h); None when C has none."""
        return C_CODES.get(self)

    @property
    def converged(self) -> bool:
        """True for the statuses that end at a minimum."""
        return self in CONVERGED


C_CODES: dict[Status, int] = {
    Status.CONVERGED_DECREMENT: 0,
    Status.CONVERGED_STEP: 1,
    Status.MAX_ITERATIONS: 2,
    Status.TRUST_REGION_COLLAPSED: 3,
    Status.NON_FINITE: 4,
    Status.STALLED_ILL_CONDITIONED: 5,
}
BY_CODE: dict[int, Status] = {code: status for status, code in C_CODES.items()}
CONVERGED = frozenset({Status.CONVERGED_DECREMENT, Status.CONVERGED_STEP,
                       Status.CONVERGED_DEGENERATE})


def from_code(code: int) -> Status:
    """The status of a C status code."""
    return BY_CODE[int(code)]
