"""nec-casadi: optimal motion estimation from multiple images by the normalized epipolar
constraint (Ma, Vidal, Hsu, Sastry 2001), with CasADi exact Hessians and C code generation.

Entry point: :func:`nec_casadi.solvers.estimate.estimate_motion`.  References: paper eq. 4.18, Section 5.
"""

__version__ = "0.1.0"
