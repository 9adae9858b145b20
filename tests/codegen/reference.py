"""The Python side the C backend is compared with, in the cost contract's terms.

``python_cost(x, D, mask, visible, loss, loss_scale)``, ``python_select(x, D, motion,
visible)`` and ``initial_with_gaps(x, visible)`` take the contract's (n, 2m-3) mask and
(n, m) visibility, and call the one Python cost (``NormalizedEpipolarCost``), the one
selection rule (``objective.constraints.select``) and the one initialization
(``solvers.estimate.initial_motion``).  References: paper eq. 4.4, 4.18, Comment 1.
"""

from __future__ import annotations

from nec_casadi.backends.casadi_vm import NormalizedEpipolarCost
from nec_casadi.objective import constraints
from nec_casadi.solvers.estimate import initial_motion


def python_cost(x, D, mask, visible=None, loss: str = "trivial", loss_scale: float = 1.0):
    """The Python (CasADi VM) cost of the contract."""
    return NormalizedEpipolarCost(x, D, mask, visible=visible, loss=loss, loss_scale=loss_scale)


def python_select(x, D, motion, visible, threshold: float = 1e-9):
    """(mask (n, 2m-3), unobservable, reduced, unseen, degenerate_configuration) of the Python rule."""
    s = constraints.select(x, D, motion, threshold, True, visible, noise_k=0.0)  # the C rule: no noise test
    return s.mask, s.unobservable, s.reduced, s.unseen, s.degenerate_configuration


def initial_with_gaps(x, visible):
    """The initialization of estimate_motion for tracks with gaps."""
    return initial_motion(x, visible)
