"""Markdown tables of a benchmark document (the README's results table).

References: issue 8 (reported quantities); paper Section 6.1 (error measures).
"""

from __future__ import annotations


def _f(v, digits: int = 3) -> str:
    if v is None:
        return "-"
    if isinstance(v, float) and abs(v) >= 1e4:
        return f"{v:.3g}"
    return f"{v:.{digits}g}"


HEADER = ("| method | time (ms) | / nec_c | / nec_python | rot. med / mean (deg) | "
          "transl. med / mean (deg) | scale err. med | reproj. RMS (px) | status |")


def case_table(doc: dict, case: str) -> list[str]:
    lines = [HEADER, "|" + "---|" * 9]
    for r in doc["results"]:
        if r["case"] != case:
            continue
        if r.get("status") != "ok":
            reason = r.get("reason") or r.get("solver_status") or r.get("status")
            lines.append(f"| {r['method']} | - | - | - | - | - | - | - | {r['status']}: {reason} |")
            continue
        t = r["time_s_median"]
        st = ", ".join(f"{k} {v}" for k, v in r.get("solver_status", {}).items())
        lines.append(
            f"| {r['method']} | {_f(t * 1e3 if t is not None else None)} | "
            f"{_f(r.get('time_ratio_to_nec_c'))} | {_f(r.get('time_ratio_to_nec_python'))} | "
            f"{_f(r['rotation_deg_median'])} / {_f(r['rotation_deg_mean'])} | "
            f"{_f(r['translation_deg_median'])} / {_f(r['translation_deg_mean'])} | "
            f"{_f(r['scale_error_median'])} | {_f(r['reprojection_rms_px'])} | {st} |"
        )
    return lines


def markdown_table(doc: dict) -> str:
    out = []
    m = doc.get("machine", {})
    out.append(f"Machine: {m.get('cpu', '?')}, {m.get('cores', '?')} cores, {m.get('platform', '')}")
    out.append("Versions: " + ", ".join(f"{k} {v}" for k, v in doc.get("versions", {}).items()))
    for c in doc.get("cases", []):
        desc = (f"{c['motions']}, n = {c['n']}, noise {c['noise_px']} px, {c['trials']} trials"
                if c["kind"] == "simulated" else f"VGG Model House, views 1-{c['m']}")
        out += ["", f"### {c['case']} ({desc})", ""]
        out += case_table(doc, c["case"])
    if doc.get("targets"):
        out += ["", "### Targets", "", "| target | value | status |", "|---|---|---|"]
        for t in doc["targets"]:
            val = t.get("ratio", t.get("time_ratio_pycolmap_ba_to_ours"))
            extra = ""
            if "rotation_deg_median" in t:
                extra = (f" (rot. med ours / BA: {_f(t['rotation_deg_median'][0])} / "
                         f"{_f(t['rotation_deg_median'][1])} deg)")
            out.append(f"| {t['target']} | {_f(val)}{extra} | {t['status']} |")
    return "\n".join(out)
