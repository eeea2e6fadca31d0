"""Benchmarks that print numbers. The last line of output is one JSON object.

    python -m ssr.bench world [trials=N] [seed=S] [profile=cpu]   # physics, rendering, oracle
    python -m ssr.bench spotq [profile=cpu] [repeats=5] [threads=2]   # Q-network cost and training speed (median)
    python -m ssr.bench ssr [profile=cpu] [repeats=R] [px=96] [rotations=16] [exact=1]   # an SSR decision
    python -m ssr.bench topple [profile=cpu] [towers=N]           # off-centre grasps on unstack towers
    python -m ssr.bench sweep [trials=3] [n_jobs=2] [rounds=1]   # one worker vs joblib, side by side (ssr.bench.sweep)
    python -m ssr.bench ab REV [world|spotq|ssr ...] [rounds=3] [KEY=VALUE ...]  # REV vs this checkout (ssr.bench.ab)

Run on an otherwise idle machine; each figure is a median over repeats where noted. Options are
typed key=value pairs (``ssr.core.keyvalue``): a typo or a wrong type is one line, exit 2.
"""
from __future__ import annotations

import json
import resource
import sys
import time
from dataclasses import field, make_dataclass

import numpy as np
import torch

from ssr.core.config import TASKS, load_profile
from ssr.core.geometry import resolution
from ssr.core.keyvalue import UsageError, at_least, key_values

# The key=value options of each benchmark and their defaults (None: an optional int), typed by
# ssr.core.keyvalue; ssr.bench.ab passes each benchmark only its own.
DEFAULTS = {
    "world": {"profile": "cpu", "trials": 50, "seed": 0},
    "spotq": {"profile": "cpu", "repeats": 5, "threads": None},   # threads: default the profile's
    "ssr": {"profile": "cpu", "repeats": 5, "px": None, "rotations": None, "exact": False},  # px, rotations: a grid
    "topple": {"profile": "cpu", "towers": 5},
    "sweep": {"trials": 3, "n_jobs": 2, "rounds": 1, "methods": "ssr_ccd,ssr_l2cd,spot_q,transporter"},
}
ARGS = {name: make_dataclass(f"{name.title()}Args", [(k, int | None if v is None else type(v), field(default=v))
                                                      for k, v in opts.items()]) for name, opts in DEFAULTS.items()}
OPTIONS = {name: set(opts) for name, opts in DEFAULTS.items()}


def peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def bench_world(profile_name: str = "cpu", trials: int = 50, seed: int = 0) -> dict:
    from tqdm import tqdm

    from ssr.methods.scripted import RandomPolicy
    from ssr.world.demonstrator import Oracle
    from ssr.world.env import BlockWorld
    from ssr.world.tasks import TASK_SPECS

    profile = load_profile(profile_name)
    out: dict = {"profile": profile_name, "trials": trials, "seed": seed, "oracle": {}}
    oracle_time = oracle_cpu = oracle_actions = 0.0
    for task in TASKS:
        world = BlockWorld(task, profile)
        wins, acts = [], []
        variants = TASK_SPECS[task].variants
        for k in tqdm(range(trials), desc=f"oracle {task}", leave=False, disable=None):
            obs = world.reset(seed + k)
            oracle = Oracle(world, variants[k % len(variants)], seed + k)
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


def _synthetic_ssr_inputs(profile, n_embedders: int = 3, n_demos: int = 2):
    """Random-init embedders and random demo frames for a grid without trained checkpoints: a
    decision's cost does not depend on the weights or the pictures."""
    from ssr.core.types import Action
    from ssr.methods.spotq.network import QNetwork
    from ssr.methods.spotq.policy import SpotQEmbedder

    px, R = profile.world.heightmap_px, profile.world.n_rotations
    rng = np.random.default_rng(0)
    torch.manual_seed(0)
    embedders = [SpotQEmbedder(QNetwork(profile.world, profile.spotq).to(memory_format=torch.channels_last),
                               f"random{m}", sha256=f"{m:064d}") for m in range(n_embedders)]

    class Step:
        def __init__(self, primitive):
            self.color = rng.integers(0, 256, (px, px, 3), dtype=np.uint8)
            self.depth = np.zeros((px, px, 3), np.float32)
            for _ in range(4):   # four 5 cm "blocks", so that the masks allow something
                r, c = rng.integers(px // 8, px - px // 8, size=2)
                k = max(1, int(0.05 / resolution(px)) // 2)
                self.depth[r - k:r + k, c - k:c + k] = 0.05
            self.action = Action(primitive, int(rng.integers(R)), int(rng.integers(px)), int(rng.integers(px)))
            self.progress_before = 2

    class Demo:
        task, steps = "synthetic", []

        def __init__(self, seed):
            self.seed = seed
            self._steps = {p: Step(p) for p in ("grasp", "place")}

        def step_at(self, progress, primitive):
            return self._steps[primitive]

    return embedders, [Demo(n) for n in range(n_demos)]


def bench_ssr(profile_name: str = "cpu", repeats: int = 5, px: int | None = None, rotations: int | None = None,
              exact: bool = False) -> dict:
    """Time one SSR-CCD decision on a demo frame, with demo ASEs cached and literally recomputed.

    px / rotations: another action grid than the profile's, with random-init embedders and random
    demo frames (no checkpoints needed). exact: the full float64 distance maps (the reference)."""
    from ssr.core.types import Observation
    from ssr.methods.see_spot_run.policy import SSRPolicy
    from ssr.world.tasks import TASK_SPECS

    overrides = {k: v for k, v in (("heightmap_px", px), ("n_rotations", rotations)) if v is not None}
    profile = load_profile(profile_name, {"world": overrides} if overrides else None)
    fold = "row"
    if overrides:
        embedders, demos = _synthetic_ssr_inputs(profile)
    else:
        from ssr.methods import load_embedders
        from ssr.records.demos import load_demos

        embedders = load_embedders(fold, profile)
        demos = load_demos(fold, profile_name, profile.eval.n_demos)
    obs_step = demos[0].step_at(2, "place")
    obs = Observation(obs_step.color, obs_step.depth, 2, True)
    kw = dict(mode="ccd", place_dilation_m=TASK_SPECS[fold].place_dilation_m,
              n_rotations=profile.world.n_rotations, px=profile.world.heightmap_px, exact=exact)
    cached, literal = SSRPolicy(embedders, demos, **kw), SSRPolicy(embedders, demos, literal=True, **kw)
    cached.act(obs)  # fills the cache, as the first step of a trial does
    t_c, t_l, parts = [], [], []
    for _ in range(repeats):  # interleaved, so both see the same machine load
        t0 = time.perf_counter()
        _, decision = cached.act(obs)
        t_c.append(time.perf_counter() - t0)
        parts.append(decision["timings"])
        t0 = time.perf_counter()
        literal.act(obs)
        t_l.append(time.perf_counter() - t0)
    c, lit = float(np.median(t_c)), float(np.median(t_l))
    return {"profile": profile_name, "fold": fold, "repeats": repeats, "heightmap_px": profile.world.heightmap_px,
            "n_rotations": profile.world.n_rotations, "synthetic": bool(overrides), "exact": bool(exact),
            "decision_s": c, "literal_decision_s": lit, "speedup_vs_literal": lit / c,
            "embed_live_s": float(np.median([p["embed_live_s"] for p in parts])),
            "match_s": float(np.median([p["match_s"] for p in parts])),
            "peak_rss_mb": peak_rss_mb(), "torch_threads": torch.get_num_threads()}


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv and argv[0] == "ab":
        from ssr.bench.ab import main as ab_main

        return ab_main(argv[1:])
    if not argv or argv[0] not in OPTIONS:
        print(__doc__)
        print("error: choose one of: world, spotq, ssr, topple, sweep, ab", file=sys.stderr)
        return 2
    what = argv[0]
    try:
        extra, a = key_values(argv[1:], ARGS[what])
        if extra:
            raise UsageError(f"{what} takes key=value options only, not {' '.join(extra)!r}")
        for key in ("trials", "repeats", "towers", "n_jobs", "rounds", "px", "rotations", "threads"):
            at_least(key, getattr(a, key, None), 1)
        if getattr(a, "profile", None) is not None:
            try:
                load_profile(a.profile)
            except ValueError as e:
                raise UsageError(str(e)) from None
    except UsageError as e:
        print(f"error: {what}: {e}", file=sys.stderr)
        return 2
    if what == "world":
        result = bench_world(a.profile, a.trials, a.seed)
    elif what == "ssr":
        result = bench_ssr(a.profile, a.repeats, a.px, a.rotations, a.exact)
    elif what == "sweep":
        from ssr.bench.sweep import bench_sweep

        result = bench_sweep(a.trials, a.n_jobs, a.rounds, a.methods)
    elif what == "topple":
        from ssr.bench.topple import bench_topple

        result = bench_topple(a.profile, a.towers)
    else:
        from ssr.bench.spotq import bench_spotq

        result = bench_spotq(a.profile, threads=a.threads, repeats=a.repeats)
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
