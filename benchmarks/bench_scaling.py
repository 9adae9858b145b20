"""Scaling in n (issue 14): time and peak memory of the whole call, up to a million tracks.

    python benchmarks/bench_scaling.py [--json docs/bench_scaling.json] [--quick]

For m = 3, n = 10^3 ... 10^6 and m = 10, n = 10^3 ... 10^5 (Table 6.1 scene, 1 px
noise, seed 0; motions XX-YY and XX-YY-... repeated):

- ``api``: ``estimate_motion(tracks, backend="c")`` in a fresh subprocess (the scene is
  simulated first, outside the timing); CPU seconds of the call (time.process_time) and
  the peak resident memory of the process (ru_maxrss, which includes the scene itself);
- ``cli``: ``nec solve FILE --backend c --json`` on the tracks file written by
  ``nec simulate``; CPU seconds (user + sys) and peak resident memory of the command,
  from os.wait4 (reading the JSON, initialization, selection, Newton in C, diagnostics,
  JSON out).

CPU time, not wall time, so that other load on the machine does not distort the ratios;
the ratio time(10 n) / time(n) is 10 for a linear call.  Targets: n = 10^6, m = 3 peak
memory under 4 GB and time(10^6) / time(10^5) <= 12.  The C library is compiled once
before the timings (NEC_CACHE_DIR).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time

M3 = (10**3, 10**4, 10**5, 10**6)
M10 = (10**3, 10**4, 10**5)
QUICK = {3: (10**3, 10**4), 10: (10**3,)}


def motions(m: int) -> str:
    pairs = ["XX", "YY", "XY", "YX", "ZY", "XZ", "YZ", "ZX", "YY"]
    return "-".join(pairs[i % len(pairs)] for i in range(m - 1))


def child_api(m: int, n: int) -> dict:
    """Run in the subprocess: simulate, then time estimate_motion(backend="c")."""
    from nec_casadi.data.scenes import SceneSpec, simulate
    from nec_casadi.solvers.estimate import estimate_motion

    tracks = simulate(SceneSpec(motions=motions(m), points=n, noise_px=1.0, seed=0))
    t0, w0 = time.process_time(), time.perf_counter()
    est = estimate_motion(tracks, backend="c")
    cpu, wall = time.process_time() - t0, time.perf_counter() - w0
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    return {"cpu_s": cpu, "wall_s": wall, "peak_bytes": peak, "status": est.status,
            "iterations": est.iterations}


def run_api(m: int, n: int) -> dict:
    code = f"import json, bench_scaling as b; print(json.dumps(b.child_api({m}, {n})))"
    env = dict(os.environ, PYTHONPATH=os.path.dirname(os.path.abspath(__file__)) + os.pathsep
               + os.environ.get("PYTHONPATH", ""))
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def run_cli_exact(m: int, n: int, folder: str) -> dict:
    """nec solve in a child reaped by os.wait4, so its own CPU time and peak memory are read."""
    path = os.path.join(folder, f"tracks_{m}_{n}.json")
    subprocess.run([sys.executable, "-m", "nec_casadi", "simulate", "--motions", motions(m), "--points",
                    str(n), "--noise-px", "1", "--seed", "0", "--out", path], check=True, capture_output=True)
    size = os.path.getsize(path)
    out_path = os.path.join(folder, "solve.json")
    w0 = time.perf_counter()
    with open(out_path, "wb") as fh:
        proc = subprocess.Popen([sys.executable, "-m", "nec_casadi", "solve", path, "--backend", "c", "--json"],
                                stdout=fh, stderr=subprocess.DEVNULL)
        _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - w0
    proc.returncode = os.waitstatus_to_exitcode(status)
    if proc.returncode != 0:
        raise RuntimeError(f"nec solve exited with {proc.returncode}")
    with open(out_path) as fh:
        res = json.load(fh)
    os.unlink(path)
    return {"cpu_s": usage.ru_utime + usage.ru_stime, "wall_s": wall, "peak_bytes": usage.ru_maxrss * 1024,
            "status": res["status"], "file_bytes": size}


def table(rows: list[dict]) -> str:
    lines = ["| m | n | call | CPU s | ratio to n/10 | wall s | peak memory (MB) | status |",
             "|---|---|---|---|---|---|---|---|"]
    prev: dict = {}
    for r in rows:
        key = (r["m"], r["call"])
        ratio = f"{r['cpu_s'] / prev[key]:.1f}" if key in prev and prev[key] > 0 else ""
        prev[key] = r["cpu_s"]
        lines.append(f"| {r['m']} | {r['n']:.0e} | {r['call']} | {r['cpu_s']:.2f} | {ratio} | {r['wall_s']:.2f} | "
                     f"{r['peak_bytes'] / 2**20:.0f} | {r['status']} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--json", help="write the measurements to this file")
    p.add_argument("--quick", action="store_true", help="n up to 10^4 (m = 3) and 10^3 (m = 10)")
    p.add_argument("--calls", default="api,cli", help="comma-separated subset of api,cli")
    args = p.parse_args(argv)
    sizes = QUICK if args.quick else {3: M3, 10: M10}
    calls = args.calls.split(",")
    run_api(3, 100)  # compile the C library for m = 3 and m = 10 once, outside the timings
    run_api(10, 100)
    rows = []
    with tempfile.TemporaryDirectory() as folder:
        for m, ns in sizes.items():
            for call in calls:
                for n in ns:
                    r = run_api(m, n) if call == "api" else run_cli_exact(m, n, folder)
                    rows.append({"m": m, "n": n, "call": call, **r})
                    print(json.dumps(rows[-1]), file=sys.stderr, flush=True)
    print(table(rows))
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"rows": rows, "command": "python benchmarks/bench_scaling.py"}, fh, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
