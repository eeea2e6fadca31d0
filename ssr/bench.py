"""Benchmarks that print numbers. The last line of output is one JSON object.

    python -m ssr.bench world [trials=N] [seed=S] [profile=cpu]   # physics, rendering, oracle
    python -m ssr.bench spotq [profile=cpu] [repeats=5]           # Q-network cost and training speed (median)
    python -m ssr.bench ssr [profile=cpu] [repeats=R]             # one SSR decision, cached vs literal
    python -m ssr.bench topple [profile=cpu] [towers=N]           # off-centre grasps on unstack towers

Run on an otherwise idle machine; each figure is a median over repeats where noted.
"""
from __future__ import annotations

import json
import resource
import sys
import time

import numpy as np
import torch

from ssr.config import TASKS, load_profile


def peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def bench_world(profile_name: str = "cpu", trials: int = 50, seed: int = 0) -> dict:
    from tqdm import tqdm

    from baselines.scripted import RandomPolicy
    from ssr.world.demonstrator import VARIANTS, Oracle
    from ssr.world.env import BlockWorld

    profile = load_profile(profile_name)
    out: dict = {"profile": profile_name, "trials": trials, "seed": seed, "oracle": {}}
    oracle_time = oracle_cpu = oracle_actions = 0.0
    for task in TASKS:
        world = BlockWorld(task, profile)
        wins, acts = [], []
        for k in tqdm(range(trials), desc=f"oracle {task}", leave=False):
            obs = world.reset(seed + k)
            oracle = Oracle(world, VARIANTS[task][k % len(VARIANTS[task])], seed + k)
            t0, c0 = time.perf_counter(), time.process_time()
            while True:
                res = world.step(oracle.act(obs))
                obs = res.obs
                if res.done:
                    break
            oracle_time += time.perf_counter() - t0
            oracle_cpu += time.process_time() - c0
            oracle_actions += world.n_actions
            wins.append(res.success)
            acts.append(world.n_actions)
        out["oracle"][task] = {"success_rate": float(np.mean(wins)), "mean_actions": float(np.mean(acts))}
        world.close()
    world = BlockWorld("stack", profile)
    rand = RandomPolicy(profile, seed=seed)
    n, t_rand = 0, 0.0
    for k in range(max(2, trials // 10)):
        obs = world.reset(seed + k)
        rand.reset({"seed": seed + k})
        t0 = time.perf_counter()
        for _ in range(profile.world.max_trial_actions):
            res = world.step(rand.act(obs)[0])
            obs, n = res.obs, n + 1
            if res.done:
                break
        t_rand += time.perf_counter() - t0
    renders = []
    for _ in range(50):
        t0 = time.perf_counter()
        world.camera.render(world.scene.p)
        renders.append(time.perf_counter() - t0)
    out["actions_per_s"] = {"random": n / t_rand, "oracle": oracle_actions / oracle_time}
    # Per second of this process's CPU time: what one core gives, whatever else the machine runs.
    out["actions_per_cpu_s"] = {"oracle": oracle_actions / oracle_cpu}
    out["render_ms"] = 1000 * float(np.median(renders))
    out["heightmap_px"] = profile.world.heightmap_px
    out["torch_threads"] = torch.get_num_threads()
    return out


def bench_ssr(profile_name: str = "cpu", repeats: int = 5) -> dict:
    """Time one SSR-CCD decision on a demo frame, with demo ASEs cached and literally recomputed."""
    from ssr.demos import load_demos
    from ssr.methods import load_embedders
    from ssr.policy import SSRPolicy
    from ssr.world.tasks import TASK_INFO

    profile = load_profile(profile_name)
    fold = "row"
    embedders = load_embedders(fold, profile)
    demos = load_demos(fold, profile_name, profile.eval.n_demos)
    obs_step = demos[0].step_at(2, "place")
    from ssr.types import Observation

    obs = Observation(obs_step.color, obs_step.depth, 2, True)
    kw = dict(mode="ccd", place_dilation_m=TASK_INFO[fold].place_dilation_m,
              n_rotations=profile.world.n_rotations, px=profile.world.heightmap_px)
    cached, literal = SSRPolicy(embedders, demos, **kw), SSRPolicy(embedders, demos, literal=True, **kw)
    cached.act(obs)  # fills the cache, as the first step of a trial does
    t_c, t_l = [], []
    for _ in range(repeats):  # interleaved, so both see the same machine load
        t0 = time.perf_counter()
        cached.act(obs)
        t_c.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        literal.act(obs)
        t_l.append(time.perf_counter() - t0)
    c, lit = float(np.median(t_c)), float(np.median(t_l))
    return {"profile": profile_name, "fold": fold, "repeats": repeats, "decision_s": c, "literal_decision_s": lit,
            "speedup_vs_literal": lit / c, "peak_rss_mb": peak_rss_mb(), "torch_threads": torch.get_num_threads()}


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if not argv or argv[0] not in ("world", "spotq", "ssr", "topple"):
        print(__doc__)
        print("error: choose one of: world, spotq, ssr, topple", file=sys.stderr)
        return 2
    what, kw = argv[0], dict(a.split("=", 1) for a in argv[1:])
    allowed = {"world": {"trials", "seed", "profile"}, "spotq": {"profile", "repeats"}, "ssr": {"profile", "repeats"},
               "topple": {"profile", "towers"}}[what]
    if set(kw) - allowed:
        print(f"error: unknown option(s) {sorted(set(kw) - allowed)} for {what}; valid: {sorted(allowed)}", file=sys.stderr)
        return 2
    profile = kw.get("profile", "cpu")
    if what == "world":
        result = bench_world(profile, int(kw.get("trials", 50)), int(kw.get("seed", 0)))
    elif what == "ssr":
        result = bench_ssr(profile, int(kw.get("repeats", 5)))
    elif what == "topple":
        from ssr.bench_topple import bench_topple

        result = bench_topple(profile, int(kw.get("towers", 5)))
    else:
        from ssr.spotq.bench import bench_spotq

        result = bench_spotq(profile, repeats=int(kw.get("repeats", 5)))
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
