"""templeRing 13-16-19 on the shared data: the wrong SIFT estimate is noted, the right Harris one is not.

Skipped with a clear message when the shared data are absent (NEC_DATA_DIR).  Numbers in
docs/real_images.md ("Wrong or ill-conditioned estimates"); re-measure with
``nec run $D/templeR00{13,16,19}.png --truth $D/templeR_par.txt --features sift --no-figures --out OUT``.
"""

from __future__ import annotations

import json
import subprocess
import sys

from nec_casadi.data.datasets import truth_for_images
from nec_casadi.data.tracks import Tracks
from nec_casadi.images.tracking import TrackOptions, track_images
from nec_casadi.pipeline import solve
from tests.conftest import NEEDS_DATA, TEMPLE

pytestmark = NEEDS_DATA
NOTE = "than those two views alone"


def _paths():
    return [TEMPLE / f"templeR{v:04d}.png" for v in (13, 16, 19)]


def test_wrong_sift_estimate_on_temple_13_16_19_is_noted_by_nec_run(tmp_path):
    """Measured: 36 tracks, 33 kept, rotation errors 12.9 22.8 deg, status converged_decrement; the
    3-view estimate fits pairs 1-2 and 2-3 74.9 and 181.8 x worse than they fit alone (threshold 24.7)."""
    out = tmp_path / "out"
    r = subprocess.run([sys.executable, "-m", "nec_casadi", "run", *map(str, _paths()), "--truth",
                        str(TEMPLE / "templeR_par.txt"), "--features", "sift", "--no-figures", "--out", str(out)],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    motion = json.loads((out / "motion.json").read_text())
    assert max(motion["errors"]["rotation_deg"]) > 5  # the silent failure this test is about
    assert any(NOTE in n for n in motion["notes"]), motion["notes"]
    assert any(NOTE in w for w in motion["warnings"])
    assert "nec run: warning: suspect minimum" in r.stderr
    assert motion["uncertainty"]["meaningful"] is False
    assert motion["uncertainty"]["status"] == "suspect_minimum"


def test_right_harris_estimate_on_temple_13_16_19_is_not_noted():
    """Matched directly.  Measured: 35 tracks, 31 kept, rotation errors 0.53 0.65 deg (predicted std
    1.3 and 2.5 deg): no note, uncertainty meaningful, the errors within 3 predicted standard deviations."""
    mot, K = truth_for_images(TEMPLE / "templeR_par.txt", _paths())
    res = track_images(_paths(), K, opt=TrackOptions(features="harris"))
    est, _ = solve(Tracks(res.tracks.points, res.tracks.K, mot))
    assert not any(NOTE in n for n in est.notes), est.notes
    assert est.uncertainty.meaningful, est.uncertainty.reason
    assert max(est.errors["rotation_deg"] / est.uncertainty.rotation_deg) < 3
