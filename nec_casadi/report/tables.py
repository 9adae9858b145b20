"""Error tables in the format of the paper's Tables 7.1-7.4.

Table 7.1/7.3 ("Motion estimate errors in degrees"): one row per consecutive
frame pair with the rotation and translation errors of Section 6.1.  Table
7.2/7.4 ("Scale estimate error"): one row per pair of consecutive translations
with the relative scale error |s~ - s| / s in percent.

``format_error_table(errors)`` takes the ``errors`` dict of a motion estimate
(:func:`nec_casadi.geometry.motion_errors`: ``rotation_deg``, ``translation_deg``,
``scale_error`` lists) and is what ``nec solve --table`` prints.

References: paper Tables 7.1-7.4, Section 6.1 (error measures).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

from nec_casadi.errors import InputError


def _values(errors: Mapping, key: str) -> list[float]:
    v = errors.get(key, [])
    if v is None:
        return []
    if not isinstance(v, Sequence) and not hasattr(v, "__len__"):
        raise InputError(f"errors[{key!r}] must be a list of numbers")
    try:
        return [float("nan") if x is None else float(x) for x in v]
    except (TypeError, ValueError):
        raise InputError(f"errors[{key!r}] must be a list of numbers") from None


def _fmt(v: float, spec: str, unit: str) -> str:
    return "n/a" if not math.isfinite(v) else f"{v:{spec}}{unit}"


def motion_error_rows(errors: Mapping, ascii_only: bool = False) -> list[tuple[str, str, str]]:
    """(frames, rotation error, translation error) per consecutive pair, as in Table 7.1."""
    deg = " deg" if ascii_only else "\N{DEGREE SIGN}"
    rot, tra = _values(errors, "rotation_deg"), _values(errors, "translation_deg")
    if len(rot) != len(tra):
        raise InputError(f"{len(rot)} rotation errors but {len(tra)} translation errors")
    return [(f"{i + 1}-{i + 2}", _fmt(r, ".2f", deg), _fmt(t, ".2f", deg))
            for i, (r, t) in enumerate(zip(rot, tra))]


def scale_error_rows(errors: Mapping) -> list[tuple[str, str]]:
    """(translations, scale error %) per consecutive translation pair, as in Table 7.2.

    Row ``i-(i+1)`` compares |p_{i+1}| / |p_i| with the truth (p_i: the motion of frames i, i+1).
    """
    return [(f"{i + 1}-{i + 2}", _fmt(100.0 * s, ".2f", "%"))
            for i, s in enumerate(_values(errors, "scale_error"))]


def _table(title: str, header: tuple[str, ...], rows: list[tuple[str, ...]]) -> list[str]:
    widths = [max(len(h), *(len(r[k]) for r in rows)) if rows else len(h)
              for k, h in enumerate(header)]
    line = "  ".join("-" * w for w in widths)
    out = [title, line, "  ".join(h.ljust(w) for h, w in zip(header, widths)), line]
    out += ["  ".join(c.ljust(w) if k == 0 else c.rjust(w) for k, (c, w) in
                      enumerate(zip(r, widths))) for r in rows]
    out.append(line)
    return out


def format_error_table(estimate_errors: Mapping, ascii_only: bool = False) -> str:
    """Tables 7.1 and 7.2 (motion errors per frame pair, scale errors) as plain text.

    ``estimate_errors``: the ``errors`` dict of ``MotionEstimate`` (or of ``motion_errors``).
    References: paper Tables 7.1-7.4.
    """
    if not isinstance(estimate_errors, Mapping):
        raise InputError("format_error_table needs the errors dict of an estimate "
                         "(rotation_deg, translation_deg, scale_error)")
    lines = _table("Motion estimate errors in degrees", ("Frames", "Rotation error",
                                                         "Translation error"),
                   motion_error_rows(estimate_errors, ascii_only))
    scales = scale_error_rows(estimate_errors)
    if scales:
        lines += [""] + _table("Scale estimate error", ("Translations", "Scale error"), scales)
    return "\n".join(lines)
