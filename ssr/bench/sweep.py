"""How a sweep scales with workers: the same comparison sample run with one worker and with
``hydra/launcher=joblib hydra.launcher.n_jobs=N``, side by side, alternating, on this machine.

    python -m ssr.bench sweep [trials=3] [n_jobs=2] [rounds=1] [methods=ssr_ccd,ssr_l2cd,spot_q,transporter]

Each run is ``python -m ssr.sweep method=<methods> fold=all trials=<trials>`` into a fresh
temporary ``out=``. Printed per run: the wall time, the summed per-trial time from the records'
index (``wall_s``: acting and physics) and the rest, which is the per-job overhead that does not
shrink with trials (imports, checkpoint and demo loading, world start-up, writing records). The
last line is one JSON object with ``speedup`` = median one-worker wall / median n_jobs wall.
"""
from __future__ import annotations

import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from ssr.records import INDEX, read_index

REPO = Path(__file__).resolve().parents[2]


def _run(methods: str, trials: int, n_jobs: int, out: Path) -> dict:
    cmd = [sys.executable, "-m", "ssr.sweep", f"method={methods}", "fold=all", f"trials={trials}", f"out={out}"]
    if n_jobs > 1:
        cmd += ["hydra/launcher=joblib", f"hydra.launcher.n_jobs={n_jobs}"]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, env={**os.environ, "TQDM_DISABLE": "1"})
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        tail = "\n".join(proc.stderr.strip().splitlines()[-8:])
        raise RuntimeError(f"the sweep with n_jobs={n_jobs} failed (exit {proc.returncode}):\n{tail}")
    rows, bad = read_index(out / INDEX)
    if bad:
        raise RuntimeError(f"the sweep with n_jobs={n_jobs} left a bad index: {bad[0]}")
    trial_s = sum(float(r["wall_s"]) for r in rows)
    jobs = len({(r["method"], r["fold"]) for r in rows})
    return {"n_jobs": n_jobs, "wall_s": round(wall, 2), "trials": len(rows), "jobs": jobs,
            "trial_s": round(trial_s, 2), "overhead_per_job_s": round((wall * n_jobs - trial_s) / max(1, jobs), 2)}


def bench_sweep(trials: int, n_jobs: int, rounds: int, methods: str) -> dict:
    runs: dict[int, list[dict]] = {1: [], n_jobs: []}
    order = [1, n_jobs]
    for r in range(rounds):
        for workers in (order if r % 2 == 0 else order[::-1]):
            with tempfile.TemporaryDirectory(prefix="ssr-bench-sweep-") as tmp:
                res = _run(methods, trials, workers, Path(tmp) / "out")
            runs[workers].append(res)
            print(f"[round {r + 1}/{rounds}] n_jobs={workers}: wall {res['wall_s']} s, trials {res['trial_s']} s, "
                  f"overhead {res['overhead_per_job_s']} s per job", file=sys.stderr)
    med = {w: statistics.median(x["wall_s"] for x in v) for w, v in runs.items()}
    return {"methods": methods, "trials": trials, "n_jobs": n_jobs, "rounds": rounds, "runs": runs,
            "median_wall_s": {str(w): m for w, m in med.items()}, "speedup": round(med[1] / med[n_jobs], 3),
            "cpus": os.cpu_count(), "loadavg": os.getloadavg()}
