"""Argument types shared by the ``nec`` parsers: values range-checked at parse time.

A bad value is an argparse error (one line, exit status 2: cli.main's parser class),
before any work starts.

- :func:`seed`: a random seed, a non-negative integer (numpy's ``default_rng``
  refuses negative seeds).
- :func:`int_in`: an integer option in [lo, hi] (counts such as trials or points,
  whose upper bound keeps a typo from allocating gigabytes).  The counts' lower bound
  (at least 1) stays each command's own check, a one-line error returned by ``main``.
- :func:`float_in`: a finite number in (lo, hi] or [lo, hi].

References: none (command line conventions).
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable


def _int(text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"invalid int value: {text!r}") from None


def int_in(lo: int | None, hi: int) -> Callable[[str], int]:
    """An argparse type: an integer in [lo, hi]; with ``lo`` None only the upper bound is checked
    here (the command checks the lower one itself, as it did before: ``main`` then returns 2)."""

    def parse(text: str) -> int:
        v = _int(text)
        if v > hi or (lo is not None and v < lo):
            raise argparse.ArgumentTypeError(f"must be an integer in [{1 if lo is None else lo}, {hi}] (got {v})")
        return v

    parse.__name__ = "int"  # argparse names the type in its messages
    return parse


def seed(text: str) -> int:
    """An argparse type: a random seed, a non-negative integer."""
    v = _int(text)
    if v < 0:
        raise argparse.ArgumentTypeError(f"a seed must be a non-negative integer (got {v})")
    return v


def float_in(lo: float, hi: float, open_low: bool = True) -> Callable[[str], float]:
    """An argparse type: a finite number in (lo, hi] (``open_low``) or [lo, hi]."""

    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"invalid float value: {text!r}") from None
        low_ok = v > lo if open_low else v >= lo
        if not (math.isfinite(v) and low_ok and v <= hi):
            interval = f"{'(' if open_low else '['}{lo:g}, {hi:g}]"
            raise argparse.ArgumentTypeError(f"must be a number in {interval} (got {text})")
        return v

    parse.__name__ = "float"
    return parse
