"""nec-casadi: optimal motion estimation from multiple images by the normalized epipolar
constraint (Ma, Vidal, Hsu, Sastry 2001), with CasADi exact Hessians and C code generation.

The public API (imported lazily, so ``import nec_casadi`` stays cheap)::

    from nec_casadi import load_tracks, estimate_motion
    est = estimate_motion(load_tracks("tracks.json"), robust=True)

References: paper eq. 4.18, Section 5.
"""

from __future__ import annotations

import importlib

__version__ = "0.1.0"

# public name -> module that defines it
_API = {
    "estimate_motion": "nec_casadi.solvers.estimate",
    "MotionEstimate": "nec_casadi.solvers.estimate",
    "NewtonOptions": "nec_casadi.solvers.newton",
    "NewtonResult": "nec_casadi.solvers.newton",
    "riemannian_newton": "nec_casadi.solvers.newton",
    "MotionManifold": "nec_casadi.solvers.manifold",
    "Tracks": "nec_casadi.data.tracks",
    "load_tracks": "nec_casadi.data.tracks",
    "tracks_from_json": "nec_casadi.data.tracks",
    "write_json_atomic": "nec_casadi.report.output",
    "noise_metric": "nec_casadi.data.tracks",
    "Motion": "nec_casadi.data.motion",
    "SceneSpec": "nec_casadi.data.scenes",
    "simulate": "nec_casadi.data.scenes",
    "Status": "nec_casadi.status",
    "NecError": "nec_casadi.errors",
    "InputError": "nec_casadi.errors",
    "CalibrationError": "nec_casadi.errors",
    "DegenerateGeometryError": "nec_casadi.errors",
    "SolverError": "nec_casadi.errors",
    "NormalizedEpipolarCost": "nec_casadi.backends.casadi_vm",
    "Evaluation": "nec_casadi.backends.casadi_vm",
    "ConstraintSelection": "nec_casadi.objective.constraints",
    "Loss": "nec_casadi.objective.losses",
    "make_loss": "nec_casadi.objective.losses",
}

__all__ = sorted(_API) + ["__version__"]


def __getattr__(name: str):
    if name in _API:
        value = getattr(importlib.import_module(_API[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'nec_casadi' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
