"""``nec derive [--out DIR] [--check]``: regenerate or check the SymPy derivations.

Runs ``derivations.generate``: writes derivations/out/{derivations.md, checks.json,
errata.md}; with ``--check`` regenerates into a temporary folder and exits 1 if
any check fails or any file differs from DIR (default: the committed folder).

References: derivations/generate.py (the paper's equations per module).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from nec_casadi.errors import InputError


def add_arguments(p: argparse.ArgumentParser) -> None:
    from nec_casadi.derivations.generate import OUT

    p.add_argument("--out", type=Path, default=OUT, help=f"output folder (default: {OUT})")
    p.add_argument("--check", action="store_true",
                   help="regenerate into a temporary folder, compare with --out, exit 1 on any difference "
                        "or failed check")


def run(args) -> int:
    from nec_casadi.derivations import generate
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise InputError(f"--out {out} is not a folder")
    if args.check and not out.is_dir():
        raise InputError(f"--check: no committed output folder {out} (run `nec derive` first)")
    return generate.run(out, args.check)
