"""The Python side the C backend is compared with, in the cost contract's terms.

``python_cost(x, D, mask, visible, loss, loss_scale)``, ``python_select(x, D, motion,
visible)`` and ``initial_with_gaps(x, visible)`` take the contract's (n, 2m-3) mask and
(n, m) visibility.  They call the one Python cost / selection / initialization of
issue 12 when present (``NormalizedEpipolarCost(..., visible=)``,
``objective.constraints.select``, ``solvers.estimate.initial_motion``), else the
per-pattern ones they replace (PartialNormalizedEpipolarCost, select_partial,
solvers.partial.partial_initialization), so the C tests run on either side of that
change.  References: paper eq. 4.4, 4.18, Comment 1.
"""

from __future__ import annotations

import importlib
import inspect
from dataclasses import replace

import numpy as np

from nec_casadi.backends.casadi_vm import NormalizedEpipolarCost
from nec_casadi.objective import constraints, visibility


def _unified_cost() -> bool:
    return "visible" in inspect.signature(NormalizedEpipolarCost).parameters


def groups_with_mask(visible, mask):
    """Visibility groups whose masks are the contract mask's first 2r-3 entries per point."""
    groups, dropped = visibility.group_by_visibility(visible)
    return [replace(g, mask=np.asarray(mask)[g.index, : 2 * len(g.views) - 3]) for g in groups], dropped


def python_cost(x, D, mask, visible=None, loss: str = "trivial", loss_scale: float = 1.0):
    """The Python (CasADi VM) cost of the contract."""
    if _unified_cost():
        return NormalizedEpipolarCost(x, D, mask, visible=visible, loss=loss, loss_scale=loss_scale)
    if visible is None or np.all(visible):
        return NormalizedEpipolarCost(x, D, mask, loss=loss, loss_scale=loss_scale)
    groups, _ = groups_with_mask(visible, mask)
    return visibility.PartialNormalizedEpipolarCost(x, D, groups, loss, loss_scale)


def python_select(x, D, motion, visible, threshold: float = 1e-9):
    """(mask (n, 2m-3), unobservable, reduced, unseen, degenerate_configuration) of the Python rule."""
    if hasattr(constraints, "select"):
        s = constraints.select(x, D, motion, threshold, True, visible)
        return s.mask, s.unobservable, s.reduced, s.unseen, s.degenerate_configuration
    n, m = np.asarray(x).shape[:2]
    groups, dropped = visibility.group_by_visibility(visible)
    ref, unobs, reduced, degenerate = visibility.select_partial(x, D, groups, motion, threshold)
    mask = np.zeros((n, 2 * m - 3))
    for g in ref:
        mask[g.index, : g.mask.shape[1]] = g.mask
    return mask, unobs, reduced, tuple(int(i) for i in dropped), degenerate


def initial_with_gaps(x, visible):
    """The initialization of estimate_motion for tracks with gaps."""
    estimate = importlib.import_module("nec_casadi.solvers.estimate")
    if hasattr(estimate, "initial_motion"):
        return estimate.initial_motion(x, visible)
    return importlib.import_module("nec_casadi.solvers.partial").partial_initialization(x, visible)
