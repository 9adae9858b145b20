"""Generate the C solver for M views: CasADi kernels, a C99 Riemannian Newton solver, a Makefile.

``generate(m, out_dir)`` writes into ``out_dir``:

- ``nec_kernels.c/.h``: CasADi ``CodeGenerator`` output of the per-constraint
  kernels ``essential_jets_4_2``, ``essential_jets_5_14``,
  ``essential_curvature_4_2``, ``essential_curvature_5_14`` and the per-(point, view)
  ``reprojection_chart_4_3`` (codegen/kernels.py); they do not depend on M or n (the C
  code loops over constraints and points);
- ``nec_config.h``: M, the number of constraints L = 2M-3, the tangent
  dimension 6M-7 and the kernels' work sizes;
- ``nec_solver.h``: the API; the solver (templates/, LIBRARY_SOURCES), one
  concept per file: ``nec_linalg.c`` (3x3 helpers, sphere basis,
  geodesic), ``nec_eigen.c`` (the eigensolver), ``nec_objective.c`` (workspace, kernels of complete tracks,
  nec_evaluate) with the per-point loops for G (4.14), its solve and the exact Hessian terms inlined from
  ``nec_point_terms.h`` (``nec_point_terms_m2.h`` at M = 2; TEMPLATE_HEADERS), ``nec_assemble.c`` (moments, gradient and Hessian assembly),
  ``nec_newton.c`` (the trust-region Riemannian Newton method of
  nec_casadi.solvers.newton), ``nec_select.c`` (constraint selection; the noise-grounded rule in
  ``nec_select_noise.c``, the epipoles' uncertainty in ``nec_noise_forms.c``, what both rules share in
  ``nec_select.h``), ``nec_pixels.c``
  (nec_solve from pixels);
- ``nec_visibility.c``: the same for tracks with missing observations (each point
  over its visible views, nec_casadi.objective.visibility; the ``visible != NULL``
  branch of the one API), with the jets of composed essential matrices of any span
  (``nec_composed_jets.c``); ``nec_internal.h`` is what the C files share;
- ``nec_triangulation.c``, ``nec_corrected_points.c``, ``nec_corrected.c``, ``nec_corrected_newton.c``: the corrected
  estimator (nec_casadi.solvers.corrected): per point the triangulated start, the correction
  (4.16) iterated to its fixed point (the measured start's two-view lanes in ``nec_measured_lanes2.c``)
  and the KKT sensitivity (``nec_corrected_kkt.h``, at M = 2 ``nec_corrected_lanes2.h``); ``nec_corrected_evaluate``
  and ``nec_corrected_newton`` (complete tracks, trivial loss); ``nec_chart.c``: the same
  for a fully constrained point in the chart of its 3D point (3 unknowns), the default path, with the
  cameras' jets and the motion level in ``nec_chart_motion.c``;
- ``nec_initialize.c``: the linear initialization of complete tracks (nec_initialize, the C
  mirror of nec_casadi.solvers.initialization.linear_initialization), its QR and SVDs in ``nec_init_svd.h``;
- ``nec_rotation_only.c``: the pure-rotation test of the degeneracy diagnostics
  (nec_casadi.diagnostics.rotation_only, its C mirror; independent of M);
- ``nec_pair_scores.c``: the two-view scores and refinements of the pair-consistency test
  (nec_casadi.diagnostics.two_view pair_scores / refine_pairs; nec_pair_scores, nec_pair_refine), with
  the residuals in ``nec_pair_residuals.h`` and the least squares of a step in ``nec_pair_lstsq.h``;
- ``nec_estimate.c``: the whole two-view estimate in one call (nec_estimate_two_view, the C mirror of
  the clean path of nec_casadi.solvers.estimate at M = 2; a defer code elsewhere);
- ``nec_solve_main.c``, ``Makefile`` (``make`` builds ``libnec.a`` and
  ``nec_solve``) and ``sample_input.txt`` (a simulated Table 6.1 scene).

Every file starts with a do-not-edit banner naming this generator module
(nec_casadi.codegen.generate), the CasADi version and the command.  The output
is deterministic: regenerating gives the same bytes (tests/codegen/test_codegen.py).

References: paper eq. 4.18, 5.10, 5.15; Section 5; Table 6.1.
"""

from __future__ import annotations

import os
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import casadi as ca
import numpy as np
from nec_casadi.codegen.kernels import all_kernels

TEMPLATES = Path(__file__).resolve().parent / "templates"
# The .c files of libnec (every build lists these: templates/Makefile's OBJ, c_backend, the tests);
# nec_kernels.c is CasADi's output, the others are templates.
LIBRARY_SOURCES = ("nec_linalg.c", "nec_eigen.c", "nec_objective.c", "nec_assemble.c", "nec_newton.c",
                   "nec_select.c", "nec_select_noise.c", "nec_noise_forms.c", "nec_pixels.c",
                   "nec_composed_jets.c", "nec_visibility.c", "nec_triangulation.c", "nec_corrected_points.c",
                   "nec_measured_lanes2.c", "nec_chart.c", "nec_chart_motion.c", "nec_corrected.c", "nec_corrected_newton.c", "nec_initialize.c",
                   "nec_rotation_only.c", "nec_pair_scores.c", "nec_estimate.c", "nec_kernels.c")
# The concept headers of static inline code, each included by the files that inline it (templates/Makefile).
TEMPLATE_HEADERS = ("nec_point_terms.h", "nec_point_terms_m2.h", "nec_select.h", "nec_pair_residuals.h", "nec_pair_lstsq.h",
                    "nec_init_svd.h", "nec_corrected_kkt.h", "nec_corrected_lanes2.h")
TEMPLATE_FILES = ("nec_solver.h", "nec_internal.h", "nec_dense.h", *TEMPLATE_HEADERS,
                  *(f for f in LIBRARY_SOURCES if f != "nec_kernels.c"), "nec_solve_main.c", "Makefile")
MAX_VIEWS = 60


@dataclass(frozen=True)
class CodegenResult:
    """What :func:`generate` wrote."""

    status: str
    views: int
    out_dir: Path
    files: tuple[str, ...]
    seconds: float


def banner_text(m: int, command: str) -> list[str]:
    return [
        "GENERATED FILE - DO NOT EDIT.",
        f"Generated by nec_casadi.codegen.generate (nec-casadi) with CasADi {ca.__version__} for M = {m} views:",
        f"  {command}",
        "Edit codegen/templates/ or codegen/kernels.py and regenerate instead.",
    ]


def _with_banner(text: str, name: str, m: int, command: str) -> str:
    lines = banner_text(m, command)
    if name.endswith((".c", ".h")):
        head = "/*\n" + "".join(f" * {ln}\n" for ln in lines) + " */\n"
    else:
        head = "".join(f"# {ln}\n" for ln in lines)
    return head + text


def kernel_sources(m: int) -> tuple[str, str]:
    """C source and header of the CasADi kernels for M views."""
    cg = ca.CodeGenerator("nec_kernels.c", {"with_header": True, "casadi_int": "int"})
    for f in all_kernels():
        cg.add(f)
    with tempfile.TemporaryDirectory() as tmp:
        cg.generate(tmp + os.sep)
        c_text = (Path(tmp) / "nec_kernels.c").read_text()
        h_text = (Path(tmp) / "nec_kernels.h").read_text()
    return c_text, h_text


def config_header(m: int) -> str:
    """Compile-time sizes and the kernels' names (nec_config.h)."""
    ks = all_kernels()
    lines = [
        "#ifndef NEC_CONFIG_H",
        "#define NEC_CONFIG_H",
        f"#define NEC_M {m}            /* views */",
        f"#define NEC_L {2 * m - 3}            /* constraints of (4.4): (j,j+1) and (j,j+2) */",
        f"#define NEC_U {6 * (m - 1)}           /* natural coordinates (omega_i, dp_i) */",
        f"#define NEC_D {6 * m - 7}           /* dimension of SO(3)^(m-1) x S^(3m-4) */",
        f'#define NEC_CASADI_VERSION "{ca.__version__}"',
        "/* work sizes: the maximum over the kernels of nec_kernels.h */",
        f"#define NEC_KERNEL_SZ_ARG {max(f.sz_arg() for f in ks)}",
        f"#define NEC_KERNEL_SZ_RES {max(f.sz_res() for f in ks)}",
        f"#define NEC_KERNEL_SZ_IW {max(f.sz_iw() for f in ks)}",
        f"#define NEC_KERNEL_SZ_W {max(f.sz_w() for f in ks)}",
    ]
    lines.append("#endif")
    return "\n".join(lines) + "\n"


def sample_spec(m: int, points: int):
    from nec_casadi.data.scenes import SceneSpec

    trans, rots = "XYZ", "YZX"
    motions = "-".join(trans[i % 3] + rots[i % 3] for i in range(m - 1))
    return SceneSpec(motions=motions, points=points, noise_px=1.0, rotation_deg=20.0 if m <= 4 else 6.0,
                     seed=0)


def sample_initial(truth):
    """A deterministic perturbation of the true motion (about 1.5 deg, 5% of |p|)."""
    from nec_casadi.data.motion import Motion
    from nec_casadi.geometry import so3_exp

    dR = so3_exp(np.array([0.02, -0.01, 0.015]))
    Rs = np.array([R @ dR for R in truth.rotations])
    ps = np.array([p + 0.05 * np.linalg.norm(p) * np.array([0.3, -0.2, 0.1]) for p in truth.translations])
    return Motion(Rs, ps)


def sample_input(m: int, points: int = 30) -> str:
    """A simulated scene in the nec_solve text format (initial motion: perturbed truth)."""
    from nec_casadi.data.scenes import simulate

    tracks = simulate(sample_spec(m, points))
    init = sample_initial(tracks.truth)
    out = [f"# simulated scene {sample_spec(m, points).motions}, 1 px noise, seed 0", f"{m} {tracks.n}"]
    out += [" ".join(f"{v:.12g}" for v in K.reshape(-1)) for K in tracks.K]
    for R, p in zip(init.rotations, init.translations):
        out.append(" ".join(f"{v:.12g}" for v in np.concatenate([R.reshape(-1), p])))
    for row in tracks.points:
        out.append(" ".join(f"{v:.6f}" for v in row.reshape(-1)))
    return "\n".join(out) + "\n"


def read_sample_input(text: str):
    """Parse the nec_solve text format: (K (m,3,3), initial Motion, points (n,m,2))."""
    from nec_casadi.data.motion import Motion

    rows = [ln.split() for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    m, n = int(rows[0][0]), int(rows[0][1])
    K = np.array([[float(v) for v in r] for r in rows[1:1 + m]]).reshape(m, 3, 3)
    mot = np.array([[float(v) for v in r] for r in rows[1 + m:m + m]])
    pts = np.array([[float(v) for v in r] for r in rows[2 * m:2 * m + n]]).reshape(n, m, 2)
    return K, Motion(mot[:, :9].reshape(-1, 3, 3), mot[:, 9:]), pts


def _write_atomic(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    tmp.replace(path)


def generate(m: int, out_dir: str | Path, command: str | None = None, sample_points: int = 30
             ) -> CodegenResult:
    """Write the generated C solver for ``m`` views into ``out_dir``.

    ``command`` is recorded in the banner (default: the equivalent ``nec codegen`` line).
    References: paper eq. 4.18, 5.10, 5.15.
    """
    from nec_casadi.errors import InputError

    if not isinstance(m, int) or m < 2 or m > MAX_VIEWS:
        raise InputError(f"--views must be an integer from 2 to {MAX_VIEWS} (got {m})")
    t0 = time.perf_counter()
    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"cannot create {out}: {exc.strerror}") from None
    command = command or f"nec codegen --views {m} --out {out_dir}"
    c_text, h_text = kernel_sources(m)
    files = {
        "nec_kernels.c": c_text,
        "nec_kernels.h": h_text,
        "nec_config.h": config_header(m),
        "sample_input.txt": sample_input(m, sample_points),
    }
    for name in TEMPLATE_FILES:
        files[name] = (TEMPLATES / name).read_text()
    try:
        for name, text in files.items():
            _write_atomic(out / name, _with_banner(text, name, m, command))
    except OSError as exc:
        raise InputError(f"cannot write to {out}: {exc.strerror}") from None
    return CodegenResult("generated", m, out, tuple(sorted(files)), time.perf_counter() - t0)


def source_fingerprint() -> str:
    """Hash of everything the generated code depends on (cache key of the C backend)."""
    import hashlib

    h = hashlib.sha256(ca.__version__.encode())
    from nec_casadi.objective import chart as chart_module

    chart = Path(chart_module.__file__)
    for p in [Path(__file__), Path(__file__).with_name("kernels.py"), chart] + [TEMPLATES / f for f in TEMPLATE_FILES]:
        h.update(p.read_bytes())
    return h.hexdigest()[:16]
