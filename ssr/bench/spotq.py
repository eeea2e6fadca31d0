"""Measured cost of the SPOT-Q network and training (``python -m ssr.bench.spotq [profile]``).

``bench_spotq()`` returns a JSON-serialisable dict:
- forward_ms: one observation, all R rotations, no grad (median of ``repeats``), profile network;
- train_step_ms: one backprop (batch 1, one rotation, forward + backward + optimiser step);
- train_actions_per_s: a short real training run on the world (``train_actions`` actions,
  physics, forwards and backprops included; the first trial's reset included), median of
  ``repeats`` runs (``train_actions_per_s_runs`` lists them);
- train_actions_per_cpu_s: the same runs per second of this process's CPU time, median: what one
  core gives even when other processes share the machine;
- peak_rss_mb: peak resident memory of this process so far;
- paper: the paper profile's network (DenseNet-121 trunks, 224 px, 16 rotations, 640 px
  padded input): forward_ms for all 16 rotations, measured on ``paper_rotations`` rotations
  and scaled (``extrapolated`` says so), no warm-up. Skip with ``paper_rotations=0``.
"""
from __future__ import annotations

import json
import resource
import sys
import tempfile
import time

import numpy as np
import torch

from ssr.core.config import load_profile
from ssr.methods.spotq.network import QNetwork


def _scene(px: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    color = rng.integers(0, 256, (px, px, 3), dtype=np.uint8)
    depth = (rng.random((px, px, 3)) * 0.1).astype(np.float32)
    return color, depth


def _median_ms(fn, repeats: int, warmup: int = 2) -> float:
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return float(np.median(times) * 1000)


def bench_network(profile_name: str = "cpu", repeats: int = 7) -> dict:
    """forward_ms (all rotations) and train_step_ms (batch 1) of one profile's network."""
    prof = load_profile(profile_name)
    torch.manual_seed(0)
    net = QNetwork(prof.world, prof.spotq)
    px = prof.world.heightmap_px
    color, depth = _scene(px)
    fwd = _median_ms(lambda: net.q_maps(color, depth, "grasp"), repeats)
    opt = torch.optim.Adam(net.parameters(), lr=1e-4)

    def train_step():
        net.train()
        out = net.forward_rotation(color[None], depth[None], "grasp", [1])[0]
        loss = torch.nn.functional.smooth_l1_loss(out[px // 2, px // 3], torch.tensor(1.0))
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()

    return {"forward_ms": round(fwd, 2), "train_step_ms": round(_median_ms(train_step, repeats), 2),
            "px": px, "n_rotations": prof.world.n_rotations, "padded_side": net.side,
            "feature_side": net.side // net.stride, "trunk": prof.spotq.trunk, "n_parameters": net.n_parameters()}


def bench_training(profile_name: str = "cpu", task: str = "stack", train_actions: int = 30) -> dict:
    """Actions per second of a short real training run (no validation, temporary directories)."""
    from ssr.methods.spotq.trainer import SpotQTrainer

    prof = load_profile(profile_name, {"spotq": {"train_actions": train_actions, "checkpoint_every_s": 1e9}})
    threads = torch.get_num_threads()
    with tempfile.TemporaryDirectory() as tmp:
        trainer = SpotQTrainer(task, prof, run_dir=f"{tmp}/run", checkpoint_dir=f"{tmp}/ck", progress_bar=False)
        torch.set_num_threads(threads)  # keep the caller's thread count, not spotq.threads
        t, cpu = time.perf_counter(), time.process_time()
        trainer.train()
        wall, cpu = time.perf_counter() - t, time.process_time() - cpu
    c = trainer.c
    return {"train_actions_per_s": round(c.actions / wall, 3), "train_actions_per_cpu_s": round(c.actions / cpu, 3),
            "train_wall_s": round(wall, 2), "train_actions": c.actions, "train_steps": c.train_steps, "task": task}


def bench_paper(rotations: int = 2) -> dict:
    """The paper profile's all-rotation forward, measured on ``rotations`` rotations (no warm-up)."""
    prof = load_profile("paper")
    torch.manual_seed(0)
    net = QNetwork(prof.world, prof.spotq)
    color, depth = _scene(prof.world.heightmap_px)
    rots = list(range(min(rotations, prof.world.n_rotations)))
    t = time.perf_counter()
    net.q_maps(color, depth, "grasp", rotations=rots)
    ms = (time.perf_counter() - t) * 1000 * prof.world.n_rotations / len(rots)
    return {"forward_ms": round(ms, 1), "extrapolated": len(rots) < prof.world.n_rotations,
            "measured_rotations": len(rots), "px": prof.world.heightmap_px, "n_rotations": prof.world.n_rotations,
            "padded_side": net.side, "feature_side": net.side // net.stride, "input_zoom": net.zoom,
            "trunk": prof.spotq.trunk, "n_parameters": net.n_parameters()}


def bench_spotq(profile_name: str = "cpu", train_actions: int = 30, paper_rotations: int = 2,
                threads: int | None = None, repeats: int = 5) -> dict:
    """All SPOT-Q measurements (see the module docstring).

    threads: torch threads; default the profile's ``spotq.threads`` (what training uses). On a
    shared 2-core machine 2 threads are much slower whenever another process holds a core."""
    torch.set_num_threads(threads or load_profile(profile_name).spotq.threads)
    out = {"profile": profile_name, "threads": torch.get_num_threads(), **bench_network(profile_name)}
    if train_actions > 0:
        runs = [bench_training(profile_name, train_actions=train_actions) for _ in range(max(1, repeats))]
        out.update(runs[-1])
        for key in ("train_actions_per_s", "train_actions_per_cpu_s"):
            out[key] = float(np.median([r[key] for r in runs]))
        out["train_actions_per_s_runs"] = [r["train_actions_per_s"] for r in runs]
    out["peak_rss_mb"] = round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1)
    if paper_rotations > 0:
        out["paper"] = bench_paper(paper_rotations)
    return out


if __name__ == "__main__":
    print(json.dumps(bench_spotq(*(sys.argv[1:2] or ["cpu"])), indent=2))
