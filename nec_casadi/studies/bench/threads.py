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


def _openblas_functions():
    for path in _loaded_openblas():
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        for name in SETTERS:
            setter = getattr(lib, name, None)
            if setter is not None:
                getter = getattr(lib, name.replace("set_num", "get_num"), None)
                return setter, getter
    return None, None


def limit_threads(n: int = 1) -> dict:
    """Set OpenBLAS and OpenCV to ``n`` threads; returns what was done and the previous counts."""
    import numpy as np

    np.linalg.eigh(np.eye(2))  # make sure the BLAS library is loaded
    done: dict = {"openblas": "not found", "opencv": "not found", "previous": {}}
    setter, getter = _openblas_functions()
    if setter is not None:
        if getter is not None:
            done["previous"]["openblas"] = int(getter())
        setter(int(n))
        done["openblas"] = n
    try:
        import cv2

        done["previous"]["opencv"] = int(cv2.getNumThreads())
        cv2.setNumThreads(int(n))
        done["opencv"] = n
    except ImportError:
        pass
    return done


def restore_threads(done: dict) -> None:
    """Undo :func:`limit_threads` (the counts it recorded as previous)."""
    prev = done.get("previous", {})
    setter, _ = _openblas_functions()
    if setter is not None and "openblas" in prev:
        setter(prev["openblas"])
    if "opencv" in prev:
        import cv2

        cv2.setNumThreads(prev["opencv"])
