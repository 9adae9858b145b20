"""Benchmarks against OpenCV, PoseLib and COLMAP (pycolmap): ``nec bench``.

References: paper Table 6.1, Section 6.1; issue 8.
"""

from nec_casadi.studies.bench.cases import BenchCase, full_cases, quick_cases, simulated_case
from nec_casadi.studies.bench.run import METHOD_NAMES, METHODS, run_benchmark

__all__ = ["BenchCase", "METHODS", "METHOD_NAMES", "full_cases", "quick_cases", "run_benchmark",
           "simulated_case"]
