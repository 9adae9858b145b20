"""The library's object code, old against new, function by function (a split that moves code between files).

    python benchmarks/compare_c_objects.py --old-dir OLD --new-dir NEW [--flags "-O3 -march=native"]

OLD and NEW are generated folders (``nec codegen --views M --out DIR``), e.g. OLD from the previous revision
with ``git archive main codegen/gen/m2 | tar -x -C /tmp/old``.  Every library source of each folder (the .c
files but nec_solve_main.c) is compiled with gcc FLAGS -std=c99 -c and disassembled by objdump; per function
the instructions with addresses, jump offsets and rip-relative displacements dropped, alignment nops
left out.  A static function
defined in several files (a concept header's helper) is compared as the list of its bodies.  Prints the
functions whose code differs, those only in one library, and the count of identical ones; exits 1 when any
differ.  Identical code means identical results and speed up to code placement.

Measured (the split of the five large templates, session 9, old = main at 7029143, one run), m = 2 and 3,
-O3 and -O3 -march=native: 166-170 functions identical; different only nec_select_constraints and
nec_select_noise (each rule's file has its own copy of nec_select.h's static helpers, which GCC now inlines
differently: pairs_at_open inlined, point_system not), nec_noise_forms (its tail call is to
forms_of_pairs renamed nec_i_noise_forms) and at m = 3 with -march=native nec_i_masked_rcond (two spill
slots swapped).
The split of nec_corrected.c and nec_corrected_points.c (old = main at 0230962): m = 2, 3, 4, both flag sets, every
function identical (179, 176, 176); m = 6 -O3 all 174, -march=native 173 (nec_i_triangulated_point: the same
1021 instructions, another stack-slot layout); m = 10 173 (measured_check: two registers swapped).
References: codegen/templates/ (the library's sources).
"""

from __future__ import annotations

import argparse
import re
import subprocess
import sys
import tempfile
from collections import defaultdict
from pathlib import Path

HEADER = re.compile(r"^[0-9a-f]+ <(.+)>:$")
TARGET = re.compile(r"[0-9a-f]+ <([^>+]+)(\+0x[0-9a-f]+)?>")


def functions(folder: Path, flags: list[str]) -> dict[str, list[tuple[str, ...]]]:
    """name -> the bodies (instruction tuples) of the functions of every library source of folder."""
    out: dict[str, list[tuple[str, ...]]] = defaultdict(list)
    with tempfile.TemporaryDirectory() as tmp:
        for src in sorted(folder.glob("*.c")):
            if src.name == "nec_solve_main.c":
                continue
            obj = Path(tmp) / (src.stem + ".o")
            subprocess.run(["gcc", *flags, "-std=c99", "-c", str(src), "-o", str(obj)], check=True)
            text = subprocess.run(["objdump", "-d", "--no-show-raw-insn", str(obj)], check=True,
                                  capture_output=True, text=True).stdout
            name, body = None, []
            for line in text.splitlines() + ["0 <end>:"]:
                m = HEADER.match(line.strip())
                if m:
                    if name is not None:
                        out[name].append(tuple(body))
                    name, body = m.group(1), []
                    continue
                if name is None or ":" not in line:
                    continue
                ins = re.sub(r"#.*$", "", line.split(":", 1)[1]).strip()
                ins = TARGET.sub(r"<\1>", ins)
                ins = re.sub(r"-?0x[0-9a-f]+\(%rip\)", "REL(%rip)", ins)  # code and data placement
                if ins and not re.match(r"^(data16 |cs )*nop", ins):
                    body.append(ins)
    return {k: sorted(v) for k, v in out.items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--old-dir", type=Path, required=True)
    ap.add_argument("--new-dir", type=Path, required=True)
    ap.add_argument("--flags", default="-O3 -march=native")
    args = ap.parse_args()
    flags = args.flags.split()
    old, new = functions(args.old_dir, flags), functions(args.new_dir, flags)
    same = [k for k in old if k in new and old[k] == new[k]]
    changed = [k for k in old if k in new and old[k] != new[k]]
    print(f"flags {' '.join(flags)}: {len(same)} functions identical, {len(changed)} differ: {changed}")
    print(f"  only old: {sorted(set(old) - set(new))}")
    print(f"  only new: {sorted(set(new) - set(old))}")
    sys.exit(1 if changed else 0)


if __name__ == "__main__":
    main()
