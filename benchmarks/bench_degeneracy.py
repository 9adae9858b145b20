"""False-alarm and detection rates of the degeneracy notes (issue 14).

    python benchmarks/bench_degeneracy.py [--trials 100]

For each seeded scene kind (20 points, Table 6.1), counts of the solves by
(converged or not, "not observable at this noise" / "not determined" note, "suspect
minimum" note).  Generic cases should carry no observability note (false alarms);
--tr-ratio 0 and 1e-6 should carry it whenever they converge.  Also the wrong minima of
XX-YY-XY at 3 px (rotation error above 5 deg) with and without a note.
"""

from __future__ import annotations

import argparse
import collections

from nec_casadi.data.scenes import SceneSpec, simulate
from nec_casadi.errors import NecError
from nec_casadi.solvers.estimate import estimate_motion

CASES = [("XX-YY", 1, 1.0), ("XY-YY", 1, 1.0), ("XX-YY", 5, 1.0), ("ZZ-YY", 1, 1.0), ("XX-YY", 1, 0.3),
         ("XY-XY", 2, 1.0), ("XX-YY-XY", 3, 1.0), ("XX-YY", 1, 0.0), ("XX-YY", 1, 1e-6),
         ("XY", 1, 1.0), ("XY", 1, 0.3), ("XY", 1, 0.0), ("XY", 1, 1e-6)]


def classify(est) -> tuple[str, str, str]:
    unobs = any("not observable" in n or "not determined" in n for n in est.notes)
    suspect = any(n.startswith("suspect") for n in est.notes)
    return ("converged" if est.converged else "not converged", "unobservable" if unobs else "-",
            "suspect" if suspect else "-")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--trials", type=int, default=100)
    p.add_argument("--backend", default="c")
    args = p.parse_args(argv)
    for motions, noise, ratio in CASES:
        counts: collections.Counter = collections.Counter()
        wrong: collections.Counter = collections.Counter()
        for seed in range(args.trials):
            tracks = simulate(SceneSpec(motions=motions, points=20, noise_px=noise, tr_ratio=ratio, seed=seed))
            try:
                est = estimate_motion(tracks, backend=args.backend)
            except NecError:
                counts["error"] += 1
                continue
            key = classify(est)
            counts[key] += 1
            if est.converged and est.errors and max(est.errors["rotation_deg"]) > 5:
                wrong["with a note" if est.notes else "without a note"] += 1
        print(f"{motions:9s} {noise:g} px T/R {ratio:g}: {dict(counts)}; converged with rotation error > 5 deg: "
              f"{dict(wrong)}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
