"""benchmarks/footprint_cold.py: callgrind_annotate's rows summed by shared object (the script's parsing)."""

import importlib.util
from pathlib import Path

SCRIPT = Path(__file__).resolve().parents[2] / "benchmarks" / "footprint_cold.py"
ROWS = """\
--------------------------------------------------------------------------------
Ir                 I1mr           D1mr         D1mw         ILmr         DLmr       DLmw
--------------------------------------------------------------------------------
4,805,241 (100.0%) 15,761 (100.0%) 4,954 (100.0%) 4,968 (100.0%) 1 (100.0%) 2 (100.0%) 3 (100.0%)  PROGRAM TOTALS
1,502,167 (31.26%) 2,560 (16.24%) 190 ( 3.84%) 616 (12.40%) 20 ( 1.0%) .  7 ( 1.0%)  ???:nec_i_evaluate_complete [/c/m2-1/libnec_m2.so]
   65,072 ( 1.35%) 1,286 ( 8.16%)   0           30 ( 0.60%) 5 ( 1.0%) 1 ( 1.0%) .   ???:nec_eigh [/c/m2-1/libnec_m2.so]
      640 ( 0.01%)    80 ( 0.51%)  10 ( 0.20%)   4 ( 0.08%) . . .  ./malloc/./malloc/malloc.c:_int_free [/usr/lib/libc.so.6]
   25,631 ( 0.53%)   849 ( 5.39%) 551 (11.12%)  36 ( 0.72%) 2 ( 1.0%) 3 ( 1.0%) 4 ( 1.0%)  /b/Python-3.11.7/Python/ceval.c:_PyEval_EvalFrameDefault'2 [/p/libpython3.11.so.1.0]
"""


def _script():
    spec = importlib.util.spec_from_file_location("footprint_cold", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_rows_are_summed_by_shared_object_and_dots_count_zero():
    got = _script().per_object(ROWS)
    assert set(got) == {"libnec_m2.so", "libc.so.6", "libpython3.11.so.1.0"}
    assert got["libnec_m2.so"] == [1502167 + 65072, 2560 + 1286, 190, 616 + 30, 25, 1, 7]
    assert got["libc.so.6"] == [640, 80, 10, 4, 0, 0, 0]
    assert got["libpython3.11.so.1.0"] == [25631, 849, 551, 36, 2, 3, 4]
