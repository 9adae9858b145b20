"""One thread for every library in the benchmark.

The Newton loop calls ``numpy.linalg.eigh`` on a small (6m-7)^2 Hessian each
iteration.  With OpenBLAS's default thread pool on a busy machine one such call
was measured at 32 ms instead of 0.17 ms (29 x 29, 2 cores, load about 6), which
swamps every timing.  The peers run single-threaded (pycolmap with
``num_threads = 1``, PoseLib has no threads), so the benchmark pins OpenBLAS
(found among the loaded libraries, as threadpoolctl does) and OpenCV to one
thread as well.

References: issue 8 (times measured on the same footing).
"""

from __future__ import annotations

import ctypes

SETTERS = ("scipy_openblas_set_num_threads64_", "scipy_openblas_set_num_threads",
           "openblas_set_num_threads64_", "openblas_set_num_threads")


def _loaded_openblas() -> list[str]:
    try:
        with open("/proc/self/maps") as fh:
            return sorted({ln.split()[-1] for ln in fh if "openblas" in ln.lower() and "/" in ln})
    except OSError:
        return []


def limit_threads(n: int = 1) -> dict:
    """Set OpenBLAS and OpenCV to ``n`` threads; returns what was done (for the JSON)."""
    import numpy as np

    np.linalg.eigh(np.eye(2))  # make sure the BLAS library is loaded
    done: dict = {"openblas": "not found", "opencv": "not found"}
    for path in _loaded_openblas():
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        for name in SETTERS:
            fn = getattr(lib, name, None)
            if fn is not None:
                fn(int(n))
                done["openblas"] = n
                break
    try:
        import cv2

        cv2.setNumThreads(int(n))
        done["opencv"] = n
    except ImportError:
        pass
    return done
