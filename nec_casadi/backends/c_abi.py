"""The ctypes mirror of codegen/templates/nec_solver.h: its structs and every entry point's signature.

One table for the whole library: :func:`nec_casadi.backends.c_build.load_library` declares it
once per compiled library, and each step's wrapper (generated_c, generated_corrected,
generated_initialization, generated_rotation_only, generated_pair_scores) calls the declared
functions directly.  Arrays are passed by address (``a.ctypes.data``: cheaper than ``data_as``).

References: codegen/templates/nec_solver.h (the C API), paper Section 5 (the solver's result).
"""

from __future__ import annotations

import ctypes
from functools import cache

VP = ctypes.c_void_p


class Options(ctypes.Structure):
    """nec_options of nec_solver.h."""

    _fields_ = [
        ("max_iterations", ctypes.c_int), ("decrement_rtol", ctypes.c_double),
        ("decrement_atol", ctypes.c_double), ("step_tol", ctypes.c_double),
        ("initial_radius", ctypes.c_double), ("max_radius", ctypes.c_double),
        ("eta", ctypes.c_double), ("degenerate_rtol", ctypes.c_double),
        ("grammian_threshold", ctypes.c_double), ("loss", ctypes.c_int),
        ("loss_scale", ctypes.c_double), ("stall_window", ctypes.c_int),
        ("stall_rtol", ctypes.c_double), ("stall_radius", ctypes.c_double),
        ("reduce", ctypes.c_int), ("model", ctypes.c_int),
    ]


@cache
def result_type(m: int):
    """The ctypes type of nec_result for ``m`` views."""
    d = 6 * m - 7
    return type(f"_Result{m}", (ctypes.Structure,), {"_fields_": [
        ("R", ctypes.c_double * 9 * (m - 1)), ("p", ctypes.c_double * 3 * (m - 1)),
        ("value", ctypes.c_double), ("gradient", ctypes.c_double * d),
        ("hessian", ctypes.c_double * (d * d)), ("iterations", ctypes.c_int),
        ("status", ctypes.c_int), ("history_length", ctypes.c_int),
        ("points_used", ctypes.c_int), ("points_left_out", ctypes.c_int),
        ("points_reduced", ctypes.c_int), ("degenerate_configuration", ctypes.c_int),
        ("message", ctypes.c_char * 160), ("eigen_valid", ctypes.c_int),
        ("eigenvalues", ctypes.c_double * d), ("eigenvectors", ctypes.c_double * (d * d)),
    ]})


class CorrectedInfo(ctypes.Structure):
    """nec_corrected_info of nec_solver.h."""

    _fields_ = [("stuck", ctypes.c_int), ("iterations", ctypes.c_int), ("singular", ctypes.c_int)]


def signatures(m: int) -> dict:
    """name -> (restype, argtypes) of every exported function of the library for ``m`` views."""
    i, f, vp = ctypes.c_int, ctypes.c_double, VP
    Res, Opt, Info = ctypes.POINTER(result_type(m)), ctypes.POINTER(Options), ctypes.POINTER(CorrectedInfo)
    return {
        "nec_evaluate": (i, [i, vp, vp, vp, vp, i, f, vp, vp, vp, vp, vp, vp]),
        # options and result by address (generated_c.solve_c passes the ints; a byref is accepted too)
        "nec_newton": (i, [i, vp, vp, vp, vp, vp, vp, vp, vp, vp]),
        "nec_solve": (i, [i, vp, vp, vp, vp, vp, Opt, Res]),
        "nec_select_constraints": (i, [i, vp, vp, vp, vp, vp, f, i, vp, Res]),
        "nec_select_noise": (i, [i, vp, vp, vp, vp, i, vp, vp, f, i, f, f, vp, vp, vp, vp, vp]),
        "nec_noise_forms": (i, [i, vp, vp, vp, vp, vp, vp, vp]),
        "nec_essential_jets": (i, [i, i, vp, vp, vp, vp, vp, vp]),
        "nec_eigh": (None, [i, vp, vp, vp]),
        # the corrected estimator (nec_corrected.c, nec_corrected_newton.c, nec_chart.c)
        "nec_corrected_evaluate": (i, [i, vp, vp, vp, vp, vp, vp, vp, vp, vp, vp, vp, Info]),
        "nec_corrected_evaluate_path": (i, [i, vp, vp, vp, vp, vp, vp, i, vp, vp, vp, vp, vp, Info, vp]),
        "nec_corrected_model": (i, [i, vp, vp, vp, vp, vp, vp, vp]),
        "nec_corrected_model_path": (i, [i, vp, vp, vp, vp, vp, vp, i, vp]),
        "nec_corrected_newton": (i, [i, vp, vp, vp, vp, vp, vp, Opt, Res, vp]),
        "nec_corrected_newton_path": (i, [i, vp, vp, vp, vp, vp, vp, vp, i, vp, vp]),
        "nec_corrected_newton_terms": (i, [i, vp, vp, vp, vp, vp, vp, vp, i, vp, vp, vp, vp, Info]),
        "nec_camera_poses_jets": (i, [vp, vp, vp, vp, vp, vp]),
        "nec_chart_kernel_difference": (f, [vp] * 5),
        # the steps around the solve (nec_initialize.c, nec_rotation_only.c, nec_pair_scores.c)
        "nec_initialize": (i, [i, vp, vp, vp]),
        "nec_rotation_only": (i, [i, vp, vp, vp, vp, vp, i, vp, vp]),
        "nec_pair_scores": (i, [i] + [vp] * 11),
        "nec_pair_refine": (i, [i] + [vp] * 13),
        "nec_pair_scores_views": (i, [i, i, vp, vp, i] + [vp] * 6),
        "nec_pair_refine_views": (i, [i, i, vp, vp, i] + [vp] * 7),
    }


def declare(lib: ctypes.CDLL, m: int) -> ctypes.CDLL:
    """``lib`` (the library for ``m`` views) with every signature of :func:`signatures` set."""
    for name, (restype, argtypes) in signatures(m).items():
        fn = getattr(lib, name)
        fn.restype, fn.argtypes = restype, argtypes
    return lib
