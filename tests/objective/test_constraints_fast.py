"""The vectorized selection (objective.constraints) against the straightforward implementation.

The reference below is the per-point, per-direction code the library had before the
vectorization (issue 13 item 5): G by a dense einsum over every view, the greedy
reduction point by point, dE/ddelta by central differences through the manifold's exp,
the epipoles' gradient noise by the per-point d x d products.  The fast paths must give
the same masks, reduced and left-out points, noise level and decision, and the same
estimate (motion, status, notes, terms), on seeded scenes with gaps, a point on a
baseline, rectilinear motion and generic motion.  References: paper eq. 4.14, Comment 1.
"""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from nec_casadi.data.tracks import Tracks, noise_metric
from nec_casadi.diagnostics import observability
from nec_casadi.geometry import essential
from nec_casadi.objective import constraints as C
from nec_casadi.solvers import estimate as est_module
from nec_casadi.solvers.estimate import estimate_motion
from nec_casadi.solvers.initialization import front_counts, signed_front_counts, triangulate_depths
from nec_casadi.solvers.manifold import MotionManifold
from tests.conftest import scene
from tests.diagnostics.test_noise_grammian import _baseline_case

# ------------------------------------------------------------------ the reference implementation


def ref_grammians(x, E, D, pairs):
    n, m, _ = x.shape
    A = np.zeros((n, m, 3, len(pairs)))
    for l, (j, k) in enumerate(pairs):
        A[:, j, :, l] += x[:, k] @ E[l].T
        A[:, k, :, l] += x[:, j] @ E[l]
    return np.einsum("ija,ijal->il", x, A), np.einsum("ijal,jab,ijbk->ilk", A, D, A)


def ref_essential_derivatives(motion, pairs, h=1e-6):
    mf = MotionManifold(motion.views)
    out = np.zeros((len(pairs), mf.dim, 3, 3))
    for a in range(mf.dim):
        e = np.zeros(mf.dim)
        e[a] = h
        up, dn = mf.exp(motion, e), mf.exp(motion, -e)
        for l, (j, k) in enumerate(pairs):
            out[l, a] = (essential(*up.pair(j, k)) - essential(*dn.pair(j, k))) / (2 * h)
    return out


def ref_motion_gradient_noise(x, dE, D, local_pairs, cov):
    out = np.zeros((x.shape[0], len(local_pairs)))
    for l, (j, k) in enumerate(local_pairs):
        Y = np.einsum("apq,iq->iap", dE[l], x[:, k])
        Z = np.einsum("aqp,iq->iap", dE[l], x[:, j])
        out[:, l] = (np.einsum("ab,iab->i", cov, (Y @ D[j]) @ Y.transpose(0, 2, 1))
                     + np.einsum("ab,iab->i", cov, (Z @ D[k]) @ Z.transpose(0, 2, 1)))
    return out


def ref_masked_rcond(G, w, ref):
    idx = np.nonzero(w)[0]
    if idx.size == 0:
        return 0.0
    return float(C.reciprocal_condition(G[np.ix_(idx, idx)][None], ref[idx][None])[0])


def ref_reduce_masks(G, ref, threshold, reduce, noise, noise_k):
    n, L = G.shape[0], G.shape[1]
    mask = np.ones((n, L))
    rc = C.reciprocal_condition(G, ref) if n else np.zeros(0)
    per = C.gradient_snr(G, noise) if noise is not None and noise_k > 0 else np.full((n, L), np.inf)
    informative = per >= noise_k**2
    snr = np.min(per, axis=1) if L else np.full(n, np.inf)
    pairs = C.constraint_pairs((L + 3) // 2)
    order = [l for l, (j, k) in enumerate(pairs) if k == j + 1] + [l for l, (j, k) in enumerate(pairs) if k == j + 2]
    for i in np.nonzero((rc < threshold) | ~np.all(informative, axis=1))[0]:
        keep = np.zeros(L)
        for l in order if reduce else ():
            if not informative[i, l]:
                continue
            trial = keep.copy()
            trial[l] = 1.0
            if ref_masked_rcond(G[i], trial, ref[i]) >= threshold:
                keep = trial
        mask[i] = keep
    return mask, rc, snr


def ref_select(x, D, motion, threshold=1e-9, reduce=True, visible=None, noise_k=C.NOISE_K, sigma=None,
               covariance=None):
    n, m, _ = x.shape
    vis = np.ones((n, m), bool) if visible is None else np.asarray(visible, bool)
    x = np.where(np.isfinite(x), x, 0.0)
    mask, rc, snr = np.zeros((n, 2 * m - 3)), np.zeros(n), np.full(n, np.inf)
    pats, inv = np.unique(vis, axis=0, return_inverse=True)
    inv = np.asarray(inv).ravel()
    groups, levels = [], np.full(n, np.nan)
    for g, pat in enumerate(pats):
        views = [int(v) for v in np.nonzero(pat)[0]]
        if len(views) < 2:
            continue
        idx = np.nonzero(inv == g)[0]
        pairs = C.visible_pairs(views)
        E = [essential(*motion.pair(j, k)) for j, k in pairs]
        sub = C.constraint_pairs(len(views))
        xs, Ds = x[idx][:, views], D[views]
        bb, G = ref_grammians(xs, E, Ds, sub)
        ref = C.column_scales(xs, E, Ds, sub)
        if noise_k > 0 and sigma is None:
            levels[idx] = C.residual_levels(bb, G, C.reciprocal_condition(G, ref))
        extra = 0.0
        if covariance is not None and noise_k > 0:
            extra = ref_motion_gradient_noise(xs, ref_essential_derivatives(motion, pairs), Ds, sub, covariance)
        groups.append((idx, len(pairs), G, ref, C.gradient_noise(E, Ds, sub), extra))
    sigma2 = (C.noise_level(levels) if sigma is None else float(sigma) ** 2) if noise_k > 0 else float("nan")
    if noise_k > 0 and C.configuration_noise([C.gradient_snr(G, sigma2 * u + e) for _, _, G, _, u, e in groups],
                                             noise_k):
        noise_k = 0.0
    for idx, L, G, ref, u, e in groups:
        gm, grc, gsnr = ref_reduce_masks(G, ref, threshold, reduce, sigma2 * u + e, noise_k)
        mask[np.ix_(idx, range(L))] = gm
        rc[idx] = grc
        snr[idx] = gsnr
    seen = vis.sum(axis=1) >= 2
    singular = seen & ((rc < threshold) | (snr < noise_k**2))
    used = mask.sum(axis=1) > 0
    return dict(mask=mask, rcond=rc, snr=snr, sigma2=sigma2, noise_k=noise_k,
                unobservable=tuple(int(i) for i in np.nonzero(singular & ~used)[0]),
                reduced=tuple(int(i) for i in np.nonzero(singular & used)[0]),
                degenerate=bool(np.any(seen) and np.sum(singular) >= 0.5 * np.sum(seen)))


# ------------------------------------------------------------------ scenes


def _hide(tr: Tracks, frac: float, seed: int) -> Tracks:
    """About ``frac`` of the observations removed, and some tracks seen in the first and last view only."""
    rng = np.random.default_rng(seed)
    pts = tr.points.copy()
    n, m = pts.shape[:2]
    pts[rng.random((n, m)) < frac] = np.nan
    pts[::7, 1:m - 1] = np.nan
    return Tracks(pts, tr.K, tr.truth)


def _scenes():
    out = [("generic", scene("XY-YZ-ZX", points=40, seed=1)),
           ("gaps", _hide(scene("XY-YZ-ZX", points=40, seed=1), 0.25, 1)),
           ("baseline point", _baseline_case(5)),
           ("rectilinear", scene("XX-XX", points=20, seed=2)),
           ("rectilinear noise-free", scene("XX-XX", points=20, noise=0.0, seed=3)),
           ("rectilinear 4 views", scene("XX-XX-XX", points=25, seed=4)),
           ("two views", scene("ZY", points=30, seed=5))]
    return out


SCENES = _scenes()
NEEDS_GCC = pytest.mark.skipif(shutil.which("gcc") is None, reason="the C backend needs gcc")


def _same_selection(fast, ref):
    assert np.array_equal(fast.mask, ref["mask"])
    assert fast.unobservable == ref["unobservable"] and fast.reduced == ref["reduced"]
    assert fast.degenerate_configuration == ref["degenerate"] and fast.noise_k == ref["noise_k"]
    np.testing.assert_allclose(fast.rcond, ref["rcond"], rtol=1e-9, atol=1e-13)
    fin = np.isfinite(ref["snr"])
    assert np.array_equal(np.isfinite(fast.snr), fin)
    if np.isfinite(ref["sigma2"]) and ref["sigma2"] > 1e-20:  # noise-free data: sigma is rounding
        np.testing.assert_allclose(fast.snr[fin], ref["snr"][fin], rtol=1e-7)
        assert fast.sigma**2 == pytest.approx(ref["sigma2"], rel=1e-12)


# ------------------------------------------------------------------ tests


@pytest.mark.parametrize("name,tr", SCENES, ids=[s[0] for s in SCENES])
def test_select_equals_the_reference(name, tr):
    rng = np.random.default_rng(7)
    x, D = tr.calibrated(), noise_metric(tr.K, tr.m)
    vis = None if np.all(tr.visible) else tr.visible
    d = 6 * tr.m - 7
    B = rng.standard_normal((d, d)) * 3e-3
    for motion in (tr.truth.normalized(), MotionManifold(tr.m).exp(tr.truth.normalized(), 0.02 * rng.standard_normal(d))):
        for threshold in (1e-9, 1e-4):
            for kw in ({}, {"covariance": B @ B.T}, {"noise_k": 0.0}, {"sigma": 0.01}):
                for reduce in (True, False):
                    _same_selection(C.select(x, D, motion, threshold, reduce, vis, **kw),
                                    ref_select(x, D, motion, threshold, reduce, vis, **kw))


def test_exact_essential_derivatives_equal_central_differences():
    rng = np.random.default_rng(3)
    for m in (2, 3, 5):
        mo = MotionManifold(m).random_point(rng)
        pairs = C.constraint_pairs(m)
        fast, fd = C.essential_derivatives(mo, pairs), ref_essential_derivatives(mo, pairs)
        assert np.max(np.abs(fast - fd)) < 1e-8 * np.max(np.abs(fd))


def test_masked_rcond_equals_the_submatrix_condition():
    rng = np.random.default_rng(4)
    tr = scene("XY-YZ-ZX", points=30, seed=6)
    x, D, mo = tr.calibrated(), noise_metric(tr.K, tr.m), tr.truth.normalized()
    pairs = C.constraint_pairs(tr.m)
    E = [essential(*mo.pair(j, k)) for j, k in pairs]
    _, G = C.grammians(x, E, D, pairs)
    ref = C.column_scales(x, E, D, pairs)
    w = (rng.random((30, len(pairs))) < 0.5).astype(float)
    w[0] = 0.0
    want = [ref_masked_rcond(G[i], w[i], ref[i]) for i in range(30)]
    np.testing.assert_allclose(C.masked_rcond(G, w, ref), want, rtol=1e-10, atol=1e-15)
    b0, G0 = ref_grammians(x, E, D, pairs)
    b1, G1 = C.grammians(x, E, D, pairs)
    np.testing.assert_allclose(G1, G0, rtol=1e-12, atol=1e-14 * np.max(np.abs(G0)))
    np.testing.assert_allclose(b1, b0, rtol=1e-12, atol=1e-14 * np.max(np.abs(b0)))


def test_signed_front_counts_are_the_counts_of_both_signs():
    tr = _hide(scene("XY-YZ-ZX", points=40, seed=1), 0.25, 1)
    x, vis, mo = tr.calibrated(), tr.visible, tr.truth.normalized()
    front, behind, seen = signed_front_counts(mo, x, vis)
    for sign, want in ((1.0, front), (-1.0, behind)):
        got = []
        for j in range(tr.m - 1):
            ok = vis[:, j] & vis[:, j + 1]
            l1, l2 = triangulate_depths(x[ok, j], x[ok, j + 1], mo.rotations[j], sign * mo.translations[j])
            got.append(int(np.sum((l1 > 0) & (l2 > 0))))
        assert list(want) == got and list(front_counts(mo, x, vis, sign)[0]) == got
    assert list(seen) == [int(np.sum(vis[:, j] & vis[:, j + 1])) for j in range(tr.m - 1)]


def _reference_select_for(x, D, motion, threshold=1e-9, reduce=True, visible=None, noise_k=C.NOISE_K, sigma=None,
                          covariance=None, backend="python"):
    r = ref_select(x, D, motion, threshold, reduce, visible, noise_k, sigma, covariance)
    n, m = x.shape[0], x.shape[1]
    counts = np.full(n, m) if visible is None else np.asarray(visible, bool).sum(axis=1)
    seen = counts >= 2
    return C.ConstraintSelection(r["mask"], r["rcond"], threshold, r["unobservable"], r["reduced"], r["degenerate"],
                                 tuple(int(i) for i in np.nonzero(~seen)[0]), r["snr"],
                                 float(np.sqrt(r["sigma2"])) if np.isfinite(r["sigma2"]) else float("nan"),
                                 r["noise_k"])


@NEEDS_GCC
@pytest.mark.parametrize("name,tr", SCENES, ids=[s[0] for s in SCENES])
def test_c_selection_equals_the_python_one(name, tr):
    """select(backend="c") (nec_select_noise) is the mirror of the Python rule: the same masks and
    decisions; sigma and the snr agree where no point's reciprocal condition is at rounding level
    (there the sign of a rounding error decides whether the point enters the noise level)."""
    rng = np.random.default_rng(8)
    x, D = tr.calibrated(), noise_metric(tr.K, tr.m)
    vis = None if np.all(tr.visible) else tr.visible
    d = 6 * tr.m - 7
    B = rng.standard_normal((d, d)) * 3e-3
    covs = ({"covariance": B @ B.T}, {"covariance": 100.0 * B @ B.T}, {"covariance": B @ B.T, "sigma": 0.01},
            {"covariance": B @ B.T, "noise_k": 0.0})  # the epipoles' forms in C (nec_noise_forms)
    for motion in (tr.truth.normalized(), MotionManifold(tr.m).exp(tr.truth.normalized(), 0.02 * rng.standard_normal(d))):
        for threshold in (1e-9, 1e-4):
            for kw in ({}, {"noise_k": 0.0}, {"sigma": 0.01}) + covs:
                for reduce in (True, False):
                    c = C.select(x, D, motion, threshold, reduce, vis, backend="c", **kw)
                    py = C.select(x, D, motion, threshold, reduce, vis, **kw)
                    assert np.array_equal(c.mask, py.mask)
                    assert (c.reduced, c.unobservable, c.unseen) == (py.reduced, py.unobservable, py.unseen)
                    assert c.degenerate_configuration == py.degenerate_configuration and c.noise_k == py.noise_k
                    np.testing.assert_allclose(c.rcond, py.rcond, rtol=1e-8, atol=1e-14)
                    seen = py.rcond[tr.visible.sum(axis=1) >= 2]
                    if np.isfinite(py.sigma) and py.sigma > 1e-10 and np.min(seen) > 1e-12:
                        assert c.sigma == pytest.approx(py.sigma, rel=1e-10)
                        fin = np.isfinite(py.snr)
                        assert np.array_equal(np.isfinite(c.snr), fin)
                        np.testing.assert_allclose(c.snr[fin], py.snr[fin], rtol=1e-8)


@NEEDS_GCC
@pytest.mark.parametrize("name,tr", SCENES, ids=[s[0] for s in SCENES])
def test_estimate_equals_the_estimate_with_the_reference_selection(name, tr, monkeypatch):
    """motion, status, masks, notes and terms of estimate_motion (C backend, whose selection runs in C;
    the re-selection at the estimate included) with the fast selection and with the reference one."""
    fast = estimate_motion(tr, backend="c")
    monkeypatch.setattr(est_module, "select", _reference_select_for)
    monkeypatch.setattr(observability, "select", _reference_select_for)
    ref = estimate_motion(tr, backend="c")
    assert fast.status == ref.status and fast.notes == ref.notes and fast.iterations == ref.iterations
    assert np.array_equal(fast.selection.mask, ref.selection.mask)
    assert fast.selection.reduced == ref.selection.reduced
    assert fast.selection.unobservable == ref.selection.unobservable
    np.testing.assert_allclose(fast.motion.rotations, ref.motion.rotations, atol=1e-12)
    np.testing.assert_allclose(fast.motion.translations, ref.motion.translations, atol=1e-12)
    np.testing.assert_allclose(fast.terms, ref.terms, rtol=1e-9, atol=1e-14)
    assert fast.degenerate == ref.degenerate and fast.degenerate_directions == ref.degenerate_directions
