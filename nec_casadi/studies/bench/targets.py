"""The speed targets of issues 5 and 8, evaluated on one benchmark run.

- m = 2, n = 100: the C solver no slower than PoseLib's TRIVIAL refinement
  (time ratio <= 1), at the same minimum; judged for ``nec_c_solver`` (the C
  Newton iteration alone, as PoseLib's call is its refinement alone) and for
  ``nec_c`` (the whole ``estimate_motion`` call).
- (m, n) = (3, 20) and (4, 50): the C solver at least 50 times faster than Ipopt
  on the constrained problem (4.3)-(4.4).
- m = 4 and 6: time ratio and accuracy difference against pycolmap bundle adjustment.
- issue 13 item 5 (:func:`speed_targets`): at (m, n) = (6, 100) and (10, 1000) the C
  solver <= 0.5x pycolmap bundle adjustment and the whole call <= 1.0x; at m = 2, n = 100
  the C solver <= 0.5x PoseLib's TRIVIAL refinement and the whole call <= 2x.  A solver is
  judged against the peer's library call alone (``poselib_trivial``, ``pycolmap_ba``: both
  sides' inputs built untimed), a whole call against the peer as a user calls it from the
  tracks (``poselib_trivial_whole``, ``pycolmap_ba_whole``: its inputs, e.g. the triangulated
  reconstruction, built in the timed call).  The whole
  call is judged twice: ``nec_c`` / ``nec_c_corrected`` (F_n / the default corrected
  estimator, from the shared start, as the peers) and ``nec_c_default_start``
  (estimate_motion's default, its own initialization included); the C solver for both
  estimators (``nec_c_solver``: F_n, ``nec_c_corrected_solver``: corrected).

Each target is a small record with ``status`` "met", "missed" or "not_measured"
(a method unavailable or a case not in the run).

References: paper eq. 4.3-4.4, 4.17-4.18.
"""

from __future__ import annotations


def _row(results: list[dict], case: str, method: str) -> dict | None:
    for r in results:
        if r["case"] == case and r["method"] == method and r.get("status") == "ok":
            return r
    return None


def _ratio(results, case, num, den) -> float | None:
    a, b = _row(results, case, num), _row(results, case, den)
    if a is None or b is None or not a.get("time_s_median") or not b.get("time_s_median"):
        return None
    return a["time_s_median"] / b["time_s_median"]


def _judge(value, ok) -> str:
    return "not_measured" if value is None else ("met" if ok(value) else "missed")


def targets(results: list[dict]) -> list[dict]:
    out = []
    for ours in ("nec_c_solver", "nec_c", "nec_python"):
        peer = "poselib_trivial" if ours == "nec_c_solver" else "poselib_trivial_whole"  # alone / from the tracks
        r = _ratio(results, "m2_n100_1px", ours, peer)
        a, b = _row(results, "m2_n100_1px", ours), _row(results, "m2_n100_1px", peer)
        same = None
        if a is not None and b is not None:
            same = a.get("rotation_diff_to_nec_python_deg_max"), b.get("rotation_diff_to_nec_python_deg_max")
        out.append({
            "target": f"{ours} no slower than {peer} at m2_n100_1px",
            "ratio": r, "status": _judge(r, lambda v: v <= 1.0) if ours != "nec_python" else "info",
            "rotation_diff_to_nec_python_deg_max": same,
        })
    for case in ("m3_n20_1px", "m4_n50_1px"):
        r = _ratio(results, case, "ipopt_constrained", "nec_c")
        out.append({"target": f"nec_c >= 50x faster than ipopt_constrained at {case}",
                    "ratio": r, "status": _judge(r, lambda v: v >= 50.0)})
        r = _ratio(results, case, "ipopt_constrained", "nec_c_solver")
        if r is not None:
            out.append({"target": f"nec_c_solver vs ipopt_constrained at {case} (report)",
                        "ratio": r, "status": "info"})
    for case in ("m4_n100_1px", "m6_n100_1px", "m4_n1000_1px", "m6_n1000_1px"):
        for ours in ("nec_c", "nec_python"):
            a, b = _row(results, case, ours), _row(results, case, "pycolmap_ba_whole")
            if a is None or b is None:
                continue
            out.append({
                "target": f"{ours} vs pycolmap_ba_whole at {case} (report)", "status": "info",
                "time_ratio_pycolmap_ba_to_ours": b["time_s_median"] / a["time_s_median"],
                "rotation_deg_median": [a["rotation_deg_median"], b["rotation_deg_median"]],
                "translation_deg_median": [a["translation_deg_median"], b["translation_deg_median"]],
                "scale_error_median": [a["scale_error_median"], b["scale_error_median"]],
            })
    out.extend(speed_targets(results))
    out.extend(accuracy_targets(results))
    return out


SPEED_TARGETS = (  # (case, peer, our method, largest time ratio ours / peer), issue 13 item 5
    # a solver against the peer's library call alone (both with their inputs built untimed), a whole
    # call against the peer called as a user calls it from the tracks (its inputs built in the call)
    ("m2_n100_1px", "poselib_trivial", "nec_c_solver", 0.5),
    ("m2_n100_1px", "poselib_trivial", "nec_c_corrected_solver", 0.5),
    ("m2_n100_1px", "poselib_trivial_whole", "nec_c", 2.0),
    ("m2_n100_1px", "poselib_trivial_whole", "nec_c_corrected", 2.0),
    ("m2_n100_1px", "poselib_trivial_whole", "nec_c_default_start", 2.0),
    ("m6_n100_1px", "pycolmap_ba", "nec_c_solver", 0.5),
    ("m6_n100_1px", "pycolmap_ba", "nec_c_corrected_solver", 0.5),
    ("m6_n100_1px", "pycolmap_ba_whole", "nec_c", 1.0),
    ("m6_n100_1px", "pycolmap_ba_whole", "nec_c_corrected", 1.0),
    ("m6_n100_1px", "pycolmap_ba_whole", "nec_c_default_start", 1.0),
    ("m10_n1000_1px", "pycolmap_ba", "nec_c_solver", 0.5),
    ("m10_n1000_1px", "pycolmap_ba", "nec_c_corrected_solver", 0.5),
    ("m10_n1000_1px", "pycolmap_ba_whole", "nec_c", 1.0),
    ("m10_n1000_1px", "pycolmap_ba_whole", "nec_c_corrected", 1.0),
    ("m10_n1000_1px", "pycolmap_ba_whole", "nec_c_default_start", 1.0),
)


def speed_targets(results: list[dict]) -> list[dict]:
    """Issue 13 item 5: time ratios ours / peer (medians of one run) against their limits."""
    out = []
    for case, peer, ours, limit in SPEED_TARGETS:
        r = _ratio(results, case, ours, peer)
        out.append({"target": f"{ours} <= {limit:g}x {peer} at {case}", "ratio": r, "limit": limit,
                    "status": _judge(r, lambda v, lim=limit: v <= lim)})
    return out


def accuracy_targets(results: list[dict]) -> list[dict]:
    """Issue 13: mean rotation error within 2% of bundle adjustment at every m.

    The reference is pycolmap_ba when it ran (Ipopt's bundle adjustment fails in some
    m >= 8 trials, docs/optimality.md), else ipopt_bundle.
    """
    out = []
    cases = sorted({r["case"] for r in results})
    for case in cases:
        b = _row(results, case, "pycolmap_ba") or _row(results, case, "ipopt_bundle")
        for ours in ("nec_python_corrected", "nec_python"):
            a = _row(results, case, ours)
            if a is None or b is None or not b.get("rotation_deg_mean"):
                continue
            r = a["rotation_deg_mean"] / b["rotation_deg_mean"]
            ref = "pycolmap_ba" if _row(results, case, "pycolmap_ba") else "ipopt_bundle"
            out.append({"target": f"{ours} mean rotation error within 2% of {ref} at {case}",
                        "ratio": r, "status": _judge(r, lambda v: v <= 1.02)})
    return out
