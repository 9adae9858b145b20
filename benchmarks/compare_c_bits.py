"""Every public entry point of the C library (nec_solver.h), old library against new, byte for byte.

    python benchmarks/compare_c_bits.py --old-dir DIR [--views 2,3,4,6] [--prefix old_] [--flags "-O3 -march=native"]

DIR holds ``{prefix}m{m}.so``: the library of another revision built with the same flags, e.g. from a worktree
at that revision with ``NEC_CACHE_DIR=/tmp/old python -c "from nec_casadi.backends.c_build import
build_library; print(build_library(6))"`` (``generated_c`` in revisions before c_build.py; or ``build_library(6, ('-O3',))`` for the portable flags).  The new
one is this tree's ``build_library(m, flags)``.  On seeded Table 6.1 scenes (two trials per m, complete tracks
and tracks with gaps), each entry point is called on both libraries with the same inputs; every output array,
return code and result-struct field (nec_result by field: padding is not compared) must be equal byte for
byte.  It prints one line per m (calls compared, mismatches) and exits 1 on any mismatch.

Measured (the split of the five large templates, session 9, old = main at 7029143, one run): m = 2, 3, 4, 6
(130, 134, 140, 158 calls), -O3 -march=native and -O3: 0 mismatches.  The comparison sees rounding: the
-O3 library against the -march=native one at m = 2 (FMA lanes) differs in 20 of the 130 calls.
The split of nec_corrected.c and nec_corrected_points.c (session 9, old = main at 0230962): 0 mismatches at
m = 2, 3, 4, 6, 10 (130, 134, 140, 158, 218 calls), both flag sets.
References: codegen/templates/nec_solver.h (the C API).
"""

from __future__ import annotations

import argparse
import ctypes
import sys
from pathlib import Path

import numpy as np

from nec_casadi.backends.c_abi import CorrectedInfo, Options, declare, result_type
from nec_casadi.backends.c_build import build_library
from nec_casadi.backends.generated_c import c_options
from nec_casadi.data.tracks import noise_metric
from nec_casadi.studies.bench.cases import case_trials, simulated_case

VP = ctypes.c_void_p


def load(path: Path, m: int) -> ctypes.CDLL:
    lib = declare(ctypes.CDLL(str(path)), m)
    lib.nec_estimate_two_view.restype = ctypes.c_int
    lib.nec_estimate_two_view.argtypes = [ctypes.c_int, VP, VP, VP, VP, ctypes.POINTER(Options), ctypes.c_int,
                                          ctypes.c_int, ctypes.c_double, ctypes.c_int, VP]
    lib.nec_status_name.restype = ctypes.c_char_p
    lib.nec_default_options.argtypes = [ctypes.POINTER(Options)]
    return lib


def ptr(a: np.ndarray | None):
    return None if a is None else a.ctypes.data


def struct_bytes(s) -> bytes:
    """The fields of a ctypes struct, concatenated (no padding)."""
    base = ctypes.addressof(s)
    return b"".join(ctypes.string_at(base + getattr(type(s), f[0]).offset, getattr(type(s), f[0]).size)
                    for f in s._fields_)


class Recorder:
    """Runs one call on a library with fresh zeroed outputs; returns everything it produced as bytes."""

    def __init__(self, m: int):
        self.m = m
        self.Res = result_type(m)

    def run(self, lib, name: str, make):
        outs, args = make()
        rc = getattr(lib, name)(*[a.ctypes.data if isinstance(a, np.ndarray) else
                                  (ctypes.byref(a) if isinstance(a, ctypes.Structure) else a) for a in args])
        blobs = [repr(rc).encode()]
        for o in outs:
            blobs.append(struct_bytes(o) if isinstance(o, ctypes.Structure) else o.tobytes())
        return blobs


SCENE_POINTS = 44  # not a multiple of 8: the two-view vector blocks (F_n's, the corrected passes') end in a partial one


def scene_inputs(m: int, seed: int):
    trial = case_trials(simulated_case(m, SCENE_POINTS, 1.0, seed + 1))[seed]
    tr = trial.tracks
    x = np.ascontiguousarray(tr.calibrated(), float).reshape(-1, 3 * m)
    D = np.ascontiguousarray(noise_metric(tr.K, m, "auto"), float).reshape(m, 9)
    start = trial.initial.normalized()
    R = np.ascontiguousarray(start.rotations, float).reshape(-1)
    P = np.ascontiguousarray(start.stacked_translation, float).reshape(-1)
    K = np.ascontiguousarray(tr.K, float).reshape(-1)
    uv = np.ascontiguousarray(tr.points, float).reshape(-1, 2 * m)
    return x, D, R, P, K, uv


def calls(m: int, seed: int) -> dict:
    """name -> (entry point, make) where make() gives (outputs, arguments)."""
    rng = np.random.default_rng(100 + seed)
    x, D, R, P, K, uv = scene_inputs(m, seed)
    n, L, d = x.shape[0], 2 * m - 3, 6 * m - 7
    mask = np.ones((n, L))
    mask[::9, -1] = 0.0
    vis = np.ones((n, m), dtype=np.intc)
    vis[rng.random((n, m)) < 0.15] = 0
    vis[::7, 1:m - 1] = 0 if m >= 3 else 1
    xg = np.where(np.repeat(vis, 3, axis=1).astype(bool), x, 0.0)
    uvg = np.where(np.repeat(vis, 2, axis=1).astype(bool), uv, np.nan)
    Res = result_type(m)
    opt = c_options(None, "trivial", 1.0)
    opt_h = c_options(None, "huber", 2.0)
    out: dict = {}

    def z(*shape, dtype=float):
        return np.zeros(shape, dtype=dtype)

    for tag, xx, vv in (("complete", x, None), ("gaps", xg, vis)):
        for loss, scale in ((0, 1.0), (1, 1.5), (2, 0.7)):
            def ev(xx=xx, vv=vv, loss=loss, scale=scale):
                o = [z(1), z(d), z(d * d), z(n)]
                return o, [n, xx, D, vv, mask, loss, scale, R, P, *o]
            out[f"evaluate/{tag}/loss{loss}"] = ("nec_evaluate", ev)
        for oname, o in (("trivial", opt), ("huber", opt_h)):
            def nw(xx=xx, vv=vv, o=o):
                res, h = Res(), z(3 * 100)
                return [res, h], [n, xx, D, vv, mask, R, P, o, res, h]
            out[f"newton/{tag}/{oname}"] = ("nec_newton", nw)

        def sv(vv=vv, uu=uv if vv is None else uvg):
            res = Res()
            return [res], [n, K, uu, vv, R, P, opt, res]
        out[f"solve/{tag}"] = ("nec_solve", sv)
        for thr, red in ((1e-9, 1), (0.3, 1), (0.3, 0), (0.8, 1)):
            def sc(xx=xx, vv=vv, thr=thr, red=red):
                res, mk = Res(), z(n * L)
                return [mk, res], [n, xx, D, vv, R, P, thr, red, mk, res]
            out[f"select/{tag}/{thr}/{red}"] = ("nec_select_constraints", sc)
        cov = np.ascontiguousarray(np.eye(d) * 1e-6 + 1e-7 * np.ones((d, d)))
        for cv, s2 in ((None, np.nan), (cov, np.nan), (cov, 1e-6)):
            def sn(xx=xx, vv=vv, cv=cv, s2=s2):
                o = [z(n * L), z(n), z(n), z(2)]
                return o, [n, xx, D, vv, None, 1, R, P, 1e-9, 1, 3.0, s2, cv, *o]
            out[f"select_noise/{tag}/{cv is None}/{s2}"] = ("nec_select_noise", sn)

    pairs = [(j, k) for j in range(m) for k in range(j + 1, m)]
    jj = np.array([p[0] for p in pairs], dtype=np.intc)
    kk = np.array([p[1] for p in pairs], dtype=np.intc)
    cov = np.ascontiguousarray(np.eye(d) * 1e-5)
    out["noise_forms"] = ("nec_noise_forms", lambda: ([f := z(18 * len(pairs))],
                                                     [len(pairs), jj, kk, R, P, D, cov, f]))
    s9 = rng.normal(size=9)
    for j, k in pairs:
        def ej(j=j, k=k):
            w = 6 * (k - j)
            o = [z(9), z(9 * w), z(w * w)]
            return o, [j, k, R, P, s9, *o]
        out[f"essential_jets/{j}{k}"] = ("nec_essential_jets", ej)
    A = rng.normal(size=(d, d))
    A = np.ascontiguousarray(A + A.T)
    out["eigh"] = ("nec_eigh", lambda: ([lam := z(d), Q := z(d * d)], [d, A, lam, Q]))

    # the corrected estimator (complete tracks)
    for path in (0, 1, 2, 3):
        def cep(path=path):
            o = [z(1), z(d), z(d * d), z(n), z(n * 3 * m), CorrectedInfo(), z(n, dtype=np.intc)]
            return o, [n, x, D, None, mask, R, P, path, *o]
        out[f"corrected_evaluate_path/{path}"] = ("nec_corrected_evaluate_path", cep)
    for path in range(8):  # the Newton entries also with NEC_START_FN (4): the history then holds both stages
        hl = 600 if path & 4 else 300

        def cnp(path=path, hl=hl):
            res, h = Res(), z(hl)
            return [res, h], [n, x, D, None, mask, R, P, opt, path, res, h]
        out[f"corrected_newton_path/{path}"] = ("nec_corrected_newton_path", cnp)

        def cnt(path=path, hl=hl):
            res, h, t, pts, info = Res(), z(hl), z(n), z(n * 3 * m), CorrectedInfo()
            return [res, h, t, pts, info], [n, x, D, None, mask, R, P, opt, path, res, h, t, pts, info]
        out[f"corrected_newton_terms/{path}"] = ("nec_corrected_newton_terms", cnt)
    for path in (0, 2):
        out[f"corrected_model_path/{path}"] = ("nec_corrected_model_path",
                                               lambda path=path: ([h := z(d * d)], [n, x, D, None, mask, R, P, path, h]))

    def ce():
        o = [z(1), z(d), z(d * d), z(n), z(n * 3 * m), CorrectedInfo()]
        return o, [n, x, D, None, mask, R, P, *o]
    out["corrected_evaluate"] = ("nec_corrected_evaluate", ce)
    out["corrected_model"] = ("nec_corrected_model", lambda: ([h := z(d * d)], [n, x, D, None, mask, R, P, h]))

    def cn():
        res, h = Res(), z(300)
        return [res, h], [n, x, D, None, mask, R, P, opt, res, h]
    out["corrected_newton"] = ("nec_corrected_newton", cn)
    # tracks with gaps: an input error before the eighteenth session, evaluated in the chart since (a
    # comparison against an older library reports this one call as a mismatch)
    out["corrected_gaps"] = ("nec_corrected_evaluate", lambda: (
        [v := z(1), g := z(d), h := z(d * d), ci := CorrectedInfo()], [n, xg, D, vis, mask, R, P, v, g, h, None, None,
                                                                       ctypes.byref(ci)]))
    s12 = rng.normal(size=12 * (m - 1))
    out["camera_poses_jets"] = ("nec_camera_poses_jets", lambda: (
        [a := z(12 * (m - 1)), Ja := z(12 * (m - 1) * d), H := z(d * d)], [R, P, s12, a, Ja, H]))
    ck = [rng.normal(size=2), np.array([1.0, 0.1, 0.1, 2.0]), rng.normal(size=4), rng.normal(size=12),
          rng.normal(size=12)]
    out["chart_kernel_difference"] = ("nec_chart_kernel_difference", lambda: ([], ck))

    # around the solve
    out["initialize"] = ("nec_initialize", lambda: ([r := z(9 * (m - 1)), p := z(3 * (m - 1))], [n, x, r, p]))
    k = m - 1
    X3 = x.reshape(n, m, 3)
    counts = np.full(k, n, dtype=np.intc)
    a = np.ascontiguousarray(np.concatenate([X3[:, j] for j in range(k)]))
    b = np.ascontiguousarray(np.concatenate([X3[:, j + 1] for j in range(k)]))
    D3 = D.reshape(m, 3, 3)
    D1 = np.ascontiguousarray(np.concatenate([D3[j, :2, :2].ravel() for j in range(k)]))
    D2 = np.ascontiguousarray(np.concatenate([D3[j + 1, :2, :2].ravel() for j in range(k)]))
    Da = np.ascontiguousarray(D[:k].ravel())
    Db = np.ascontiguousarray(D[1:].ravel())
    Rk = np.ascontiguousarray(R[:9 * k])
    pk = np.ascontiguousarray(P[:3 * k] * 3.0)
    stop = np.full(k, 1e-12)
    for steps in (0, 5):
        out[f"rotation_only/{steps}"] = ("nec_rotation_only", lambda steps=steps: (
            [S := z(k)], [k, counts, a, b, D1, D2, steps, None, S]))
    out["pair_scores"] = ("nec_pair_scores", lambda: (
        [v := z(k), pr := z(k), rn := z(9 * k), pn := z(3 * k)], [k, counts, a, b, Da, Db, Rk, pk, v, pr, rn, pn]))
    out["pair_refine"] = ("nec_pair_refine", lambda: (
        [st := z(k), be := z(k), rn := z(9 * k), pn := z(3 * k), cv := z(k, dtype=np.intc)],
        [k, counts, a, b, Da, Db, Rk, pk, stop, st, be, rn, pn, cv]))
    views = np.arange(k, dtype=np.intc)
    idx = np.ascontiguousarray(np.concatenate([np.arange(n)] * k).astype(np.intc))
    out["pair_scores_views"] = ("nec_pair_scores_views", lambda: (
        [o := z(16 * k)], [n, m, x, D, k, views, counts, idx, Rk, pk, o]))
    out["pair_refine_views"] = ("nec_pair_refine_views", lambda: (
        [o := z(17 * k)], [n, m, x, D, k, views, counts, idx, Rk, pk, stop, o]))
    for est in (0, 1):
        for path in (0, 2):
            for st in ("given", "none"):
                def et(est=est, path=path, st=st):
                    o = z(64 + 4 * n)
                    R0, p0 = (R, P) if st == "given" else (None, None)
                    return [o], [n, x, D, R0, p0, opt, est, path, 1e-9, 1, o]
                out[f"estimate_two_view/{est}/{path}/{st}"] = ("nec_estimate_two_view", et)
    return out


def compare(m: int, old, new, seeds=(0, 1)) -> tuple[int, list[str]]:
    rec = Recorder(m)
    total, bad = 0, []
    for lib in (old, new):
        o = Options()
        lib.nec_default_options(ctypes.byref(o))
        if lib is old:
            o_old = struct_bytes(o)
        elif struct_bytes(o) != o_old:
            bad.append("default_options")
    if [old.nec_status_name(c) for c in range(-3, 7)] != [new.nec_status_name(c) for c in range(-3, 7)]:
        bad.append("status_name")
    total += 2
    for seed in seeds:
        for key, (name, make) in calls(m, seed).items():
            total += 1
            if rec.run(old, name, make) != rec.run(new, name, make):
                bad.append(f"seed{seed}:{key}")
    return total, bad


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--old-dir", type=Path, required=True)
    ap.add_argument("--views", default="2,3,4,6")
    ap.add_argument("--prefix", default="old_")
    ap.add_argument("--flags", default="-O3 -march=native")
    args = ap.parse_args()
    flags = tuple(args.flags.split())
    failed = False
    for m in (int(v) for v in args.views.split(",")):
        old = load(args.old_dir / f"{args.prefix}m{m}.so", m)
        new = load(build_library(m, flags), m)
        total, bad = compare(m, old, new)
        failed |= bool(bad)
        print(f"m{m} flags {' '.join(flags)}: {total} calls compared, {len(bad)} mismatches {bad[:8]}", flush=True)
    sys.exit(1 if failed else 0)


if __name__ == "__main__":
    main()
