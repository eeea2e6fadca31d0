"""The test-time See-SPOT-Run policy (paper Alg. 1): embed, correspond, select the best
policy-demo pair (PDP) and act.

Per step, with M embedding functions and the N demos that have a step for the current
(progress, primitive):
1. Embed: each E_m on the live frame once (M embeds; Alg. 1 line 6 is loop-invariant in n), and
   on each demo frame once per (policy, demo, progress, primitive), cached in memory and,
   with ``cache_dir``, on disk. ``literal=True`` is Alg. 1 as written: the live frame embedded
   once per PDP and the demo ASEs recomputed on every call (for benchmarking; same result).
2. Correspond: :func:`ssr.methods.see_spot_run.correspond.f_corr_maps` over all PDPs (L2CD or CCD); the demo maps
   keep their row norms for the trial (:class:`ssr.methods.see_spot_run.correspond.ASEMap`).
3. Select: the PDP with the smallest delta (ties: first pair, policy then demo order, or with
   ``tie_break="l2cd"`` the tied pair with the smallest L2CD) and act on its live match. The
   decision record counts the pairs tied at the minimum (``n_tied``).

Masks: like the original code (``docs/original_protocol.md`` §6), the test task's SPOT-Q action
masks restrict both the live match and the demo re-match; Alg. 1/2 do not mention them.
``masks=False`` is the ablation that lets every action take part.

Progress is clipped to 1..3: demos hold steps for progress 1..3 only, because progress 4
means the task is complete and the trial ends before another action is asked for.

The original code's handicaps (``docs/original_code.md``; all off by default):
``demo_history="copies"`` embeds each demo frame with its depth-history channels replaced by
copies of the current one (live frames keep their real history); ``drop_unstack_grasp`` (CCD)
leaves the unstack policy out of every grasp decision, so its pairs are not in that decision's
record; ``rematch_rotations="demo_action"`` (CCD) searches the re-match at the demo action's
rotation only; ``original_code`` sets them with the original's CCD reference and smoothing
(``ssr.methods.see_spot_run.options.original_code_settings``). The original's backprop during
testing is not reproduced (``docs/original_code.md`` says why).
"""
from __future__ import annotations

import hashlib
import os
import time
import warnings
from pathlib import Path
from typing import Callable, Protocol, Sequence

import numpy as np
import torch

from ssr.core.geometry import action_xy, pixel_to_world, unflat_index
from ssr.core.types import Action, Observation
from ssr.methods.see_spot_run.correspond import (
    CCD_QUANTUM_M,
    CCD_REFERENCES,
    MODES,
    TIE_BREAKS,
    ASEMap,
    f_corr_maps,
    same_rotation,
    select_pair_ties,
)
from ssr.methods.see_spot_run.options import (
    DEMO_HISTORIES,
    DROPPED_GRASP_TASK,
    REMATCH_ROTATIONS,
    check_original_code,
    original_code_settings,
)
from ssr.methods.spotq.policy import spotq_hashes
from ssr.records.demos import DemoError

MaskFn = Callable[[np.ndarray, str, "float | None", int], np.ndarray]


class Embedder(Protocol):
    """An embedding function E_m: a SPOT-Q network without its final linear layer."""

    name: str
    sha256: str

    def embed(self, color: np.ndarray, depth: np.ndarray, primitive: str) -> torch.Tensor:
        """color (px, px, 3) uint8, depth (px, px, 3) float32 m -> ASEs (R, px, px, D)."""


class DemoStepLike(Protocol):
    color: np.ndarray       # (px, px, 3) uint8
    depth: np.ndarray       # (px, px, 3) float32, metres
    action: Action
    progress_before: int


class DemoLike(Protocol):
    """A demo of the test task; one loaded from a file (``ssr.records.demos.Demo``) also has its
    ``sha256``, which enters every trial's fingerprint."""

    task: str
    seed: int
    steps: list

    def step_at(self, progress: int, primitive: str) -> DemoStepLike:
        """Raise ssr.records.demos.DemoError (a ValueError) when the demo lacks that step."""


def _tensor_sha256(t: torch.Tensor) -> str:
    """sha256 of a CPU tensor's dtype, shape and bytes."""
    t = t.detach().cpu().contiguous()
    h = hashlib.sha256(f"{t.dtype}{tuple(t.shape)}".encode())
    h.update(t.numpy().tobytes())
    return h.hexdigest()


def _frame_hash(step: DemoStepLike, depth: np.ndarray) -> str:
    """12 hex digits identifying a demo frame (its colour and the ``depth`` it is embedded with)
    and action, so a stale disk cache never matches."""
    h = hashlib.sha1()
    h.update(np.ascontiguousarray(step.color).tobytes())
    h.update(np.ascontiguousarray(depth, dtype=np.float32).tobytes())
    a = step.action
    h.update(f"{a.primitive},{a.rot},{a.row},{a.col}".encode())
    return h.hexdigest()[:12]


def copied_history(depth: np.ndarray) -> np.ndarray:
    """(px, px, 3) [h_k, h_k-1, h_k-2] -> (px, px, 3) float32 [h_k, h_k, h_k]: the original's demo
    loader read the current frame where it meant the history frames."""
    d = np.asarray(depth, dtype=np.float32)
    return np.ascontiguousarray(np.repeat(d[..., :1], 3, axis=-1))


def embedder_task(e: Embedder) -> str:
    """The task an embedder was trained on: its sidecar's ``task`` (a fine-tuned one's base task),
    else its name up to the first "-" (``unstack-ft-row`` -> ``unstack``)."""
    sidecar = getattr(e, "sidecar", None) or {}
    return str(sidecar.get("task") or e.name).split("-", 1)[0]


class SSRPolicy:
    """SSR-CCD / SSR-L2CD over M embedders and N demos of the test task.

    embedders: the M embedding functions (leave-one-out: the test task's own policy excluded).
    demos: the N demos of the test task. mode: "ccd" or "l2cd". place_dilation_m: the task's
    place-mask dilation (None = no place mask), passed to the mask function. n_rotations, px:
    the action grid (A = n_rotations * px * px). mask_fn: ``(height (px, px) float32 m,
    primitive, place_dilation_m, px) -> (px, px) bool``; default ``ssr.methods.spotq.masks.action_mask``.
    masks: apply the masks to live and demo maps (the original's behaviour); False = ablation.
    original_code, demo_history, drop_unstack_grasp, rematch_rotations: the original code's
    handicaps (module docstring).
    tie_break: "first" (the original's argmin order) or "l2cd" (exact CCD ties broken by L2CD).
    exact: build the full float64 distance maps (``ssr.methods.see_spot_run.correspond``'s reference; the same
    decisions, slower: for benchmarking).
    train_steps, annotated_actions: the costs Table 4 reports (``ssr.methods.protocol.Policy``), as
    the builder counts them: 0 steps for SSR (no training on the test task), the fine-tuning steps
    for SSR-ft; the demos' actions for both.
    """

    def __init__(self, embedders: Sequence[Embedder], demos: Sequence[DemoLike], mode: str,
                 place_dilation_m: float | None, n_rotations: int, px: int, *, literal: bool = False,
                 cache_dir: str | os.PathLike | None = None, ccd_reference: str = "demo_action",
                 smooth_sigma_px: float = 0.0, mask_fn: MaskFn | None = None, masks: bool = True,
                 tie_break: str = "first", exact: bool = False, train_steps: int = 0, annotated_actions: int = 0,
                 original_code: bool = False, demo_history: str = "real", drop_unstack_grasp: bool = False,
                 rematch_rotations: str = "all"):
        check_original_code(bool(original_code), float(smooth_sigma_px))
        if not embedders:
            raise ValueError("SSRPolicy needs at least one embedder")
        if not demos:
            raise ValueError("SSRPolicy needs at least one demo")
        if mode not in MODES:
            raise ValueError(f"unknown mode {mode!r}; valid: {', '.join(MODES)}")
        if ccd_reference not in CCD_REFERENCES:
            raise ValueError(f"unknown ccd_reference {ccd_reference!r}; valid: {', '.join(CCD_REFERENCES)}")
        if tie_break not in TIE_BREAKS:
            raise ValueError(f"unknown tie_break {tie_break!r}; valid: {', '.join(TIE_BREAKS)}")
        if not isinstance(masks, bool):
            raise TypeError(f"masks must be true or false, got {masks!r}")
        if n_rotations < 1 or px < 1:
            raise ValueError(f"n_rotations={n_rotations} and px={px} must be >= 1")
        for e in embedders:
            for attr in ("name", "sha256", "embed"):
                if not hasattr(e, attr):
                    raise TypeError(f"embedder {e!r} lacks {attr!r} (see ssr.methods.see_spot_run.policy.Embedder)")
            if cache_dir is not None and not (isinstance(e.sha256, str) and e.sha256):
                raise ValueError(f"embedder {e.name!r} needs a non-empty sha256 to use cache_dir")
        if demo_history not in DEMO_HISTORIES:
            raise ValueError(f"unknown demo_history {demo_history!r}; valid: {', '.join(DEMO_HISTORIES)}")
        if rematch_rotations not in REMATCH_ROTATIONS:
            raise ValueError(f"unknown rematch_rotations {rematch_rotations!r}; valid: {', '.join(REMATCH_ROTATIONS)}")
        if mask_fn is None:
            from ssr.methods.spotq.masks import action_mask as mask_fn
        eff = original_code_settings(mode, int(px), original_code=bool(original_code), ccd_reference=ccd_reference,
                                     smooth_sigma_px=smooth_sigma_px, demo_history=demo_history,
                                     drop_unstack_grasp=bool(drop_unstack_grasp), rematch_rotations=rematch_rotations)
        ccd_reference, smooth_sigma_px = eff["ccd_reference"], eff["smooth_sigma_px"]
        self.original_code = bool(original_code)
        self.demo_history, self.drop_unstack_grasp = eff["demo_history"], eff["drop_unstack_grasp"]
        self.rematch_rotations = eff["rematch_rotations"]
        # per embedder: left out of every grasp decision (drop_unstack_grasp, CCD only)
        self._no_grasp = [self.drop_unstack_grasp and embedder_task(e) == DROPPED_GRASP_TASK for e in embedders]
        if all(self._no_grasp):
            raise ValueError(f"drop_unstack_grasp leaves no embedder for grasps: every one is a {DROPPED_GRASP_TASK} "
                             "policy; add another task's policy or leave drop_unstack_grasp and original_code off")
        # the decision record lists the switches only when one was asked for (default records unchanged)
        self._record_switches = (self.original_code or demo_history != "real" or bool(drop_unstack_grasp)
                                 or rematch_rotations != "all")
        self.embedders = list(embedders)
        self.demos = list(demos)
        self.mode = mode
        self.place_dilation_m = place_dilation_m
        self.R, self.px = int(n_rotations), int(px)
        self.A = self.R * self.px * self.px
        self.literal = bool(literal)
        self.cache_dir = None if cache_dir is None else Path(cache_dir)
        self.ccd_reference = ccd_reference
        self.smooth_sigma_px = float(smooth_sigma_px)
        self.mask_fn = mask_fn
        self.masks = masks
        self.tie_break = tie_break
        self.exact = bool(exact)
        self.train_steps = int(train_steps)
        self.annotated_actions = int(annotated_actions)
        self.xy = action_xy(self.R, self.px)          # (A, 2) metres
        self._ase_cache: dict[tuple[int, int, int, str], ASEMap] = {}   # (m, n, p, prim) -> (A, D) map
        self._mask_cache: dict[tuple[int, int, str], np.ndarray] = {}         # (n, p, prim) -> (A,)
        self.reset({})

    @property
    def method(self) -> str:
        return f"ssr_{self.mode}"

    @property
    def checkpoint_hashes(self) -> dict[str, str | None]:
        return spotq_hashes(self.embedders)

    @property
    def demo_hashes(self) -> dict[str, str]:
        return {f"demo-{d.task}-{i}": d.sha256 for i, d in enumerate(self.demos) if getattr(d, "sha256", None)}

    def reset(self, trial_info: dict) -> None:
        """Start a trial: clears per-trial state, keeps the demo ASE cache."""
        self.trial_info = dict(trial_info)
        self.step_count = 0

    # ------------------------------------------------------------------------- helpers
    def _mask(self, height: np.ndarray, primitive: str, where: str) -> np.ndarray | None:
        """(px, px) height -> (A,) bool mask broadcast over rotations; None if it masks everything
        or masks are off."""
        if not self.masks:
            return None
        mk = np.asarray(self.mask_fn(np.asarray(height, dtype=np.float32), primitive, self.place_dilation_m, self.px))
        if mk.shape != (self.px, self.px) or mk.dtype != np.bool_:
            raise ValueError(f"mask_fn returned {mk.dtype} {mk.shape} for the {where} frame; "
                             f"expected bool ({self.px}, {self.px})")
        if not mk.any():
            return None
        return np.broadcast_to(mk[None], (self.R, self.px, self.px)).reshape(-1)

    def _embed(self, m: int, color: np.ndarray, depth: np.ndarray, primitive: str) -> torch.Tensor:
        """Run embedder m -> (A, D) ASEs, flat order (rot, row, col)."""
        e = self.embedders[m]
        with torch.no_grad():
            H = e.embed(color, depth, primitive)
        if not isinstance(H, torch.Tensor):
            raise TypeError(f"embedder {e.name!r} returned {type(H).__name__}, expected a torch.Tensor")
        if H.ndim != 4 or tuple(H.shape[:3]) != (self.R, self.px, self.px):
            raise ValueError(f"embedder {e.name!r} returned shape {tuple(H.shape)}; expected "
                             f"(R, px, px, D) with R={self.R}, px={self.px}")
        return H.detach().reshape(self.A, -1)

    def _demo_depth(self, step: DemoStepLike) -> np.ndarray:
        """The (px, px, 3) depth a demo frame is embedded with: its own, or with demo_history="copies"
        the current frame in all three channels."""
        return step.depth if self.demo_history == "real" else copied_history(step.depth)

    def _cache_path(self, m: int, demo: DemoLike, step: DemoStepLike, depth: np.ndarray, p: int,
                    primitive: str) -> Path:
        """Keyed on the embedder's checkpoint, the frame as embedded (``depth``) and the demo
        history rule, so an ASE made under another rule is never served."""
        idx = next((i for i, s in enumerate(getattr(demo, "steps", [])) if s is step), None)
        where = f"step{idx}" if idx is not None else f"p{p}"
        rule = "" if self.demo_history == "real" else f"_h{self.demo_history}"
        name = (f"{demo.task}_seed{demo.seed}_{where}_{primitive}_R{self.R}_px{self.px}{rule}_"
                f"{_frame_hash(step, depth)}.pt")
        return self.cache_dir / self.embedders[m].sha256 / name

    def _demo_ase(self, m: int, n: int, step: DemoStepLike, p: int, primitive: str, stats: dict) -> ASEMap:
        """Demo ASE map (A, D) of embedder m on demo n's frame, from memory, disk or a fresh embed."""
        key = (m, n, p, primitive)
        if not self.literal and key in self._ase_cache:
            stats["cache_hits"] += 1
            return self._ase_cache[key]
        path, depth = None, self._demo_depth(step)
        if not self.literal and self.cache_dir is not None:
            path = self._cache_path(m, self.demos[n], step, depth, p, primitive)
            if path.exists():
                try:
                    entry = torch.load(path, weights_only=True)
                    H, problem = entry["ase"], self._cache_problem(entry, m)
                    if problem is None:
                        stats["cache_hits"] += 1
                        stats["disk_hits"] += 1
                        self._ase_cache[key] = H = ASEMap(H)
                        return H
                    warnings.warn(f"ignoring demo ASE cache {path}: {problem}; recomputing it")
                except Exception as err:  # any unreadable cache file is recomputed, never fatal
                    warnings.warn(f"ignoring unreadable demo ASE cache {path}: {err}")
        H = self._embed(m, step.color, depth, primitive)
        stats["demo_embeds"] += 1
        if self.literal:
            return ASEMap(H)
        H = H.clone()   # never alias a buffer the embedder may reuse
        if path is not None:
            from ssr.core.checkpoints import atomic_torch_save

            ase = H.cpu().contiguous()
            path.parent.mkdir(parents=True, exist_ok=True)
            atomic_torch_save(path, {"ase": ase, "embedder": self.embedders[m].name,
                                     "embedder_sha256": self.embedders[m].sha256, "sha256": _tensor_sha256(ase),
                                     "demo_history": self.demo_history})
        self._ase_cache[key] = H = ASEMap(H)
        return H

    def _cache_problem(self, entry: dict, m: int) -> str | None:
        """Why a loaded cache entry cannot be used (None: it can): it must be of embedder m's
        checkpoint, (A, D), made under this policy's demo history rule (entries from before the rule
        existed are "real"), and its values must hash to the sha256 stored when it was written
        (a zeroed or edited entry would change decisions under an unchanged fingerprint)."""
        H = entry.get("ase")
        if not isinstance(H, torch.Tensor) or H.ndim != 2 or H.shape[0] != self.A:
            return f"shape {tuple(getattr(H, 'shape', ()))}, expected ({self.A}, D)"
        if entry.get("embedder_sha256") != self.embedders[m].sha256:
            return "written for another checkpoint (or before entries were verified)"
        if entry.get("demo_history", "real") != self.demo_history:
            return f"made with demo_history={entry.get('demo_history', 'real')}, not {self.demo_history}"
        if entry.get("sha256") != _tensor_sha256(H):
            return "its values do not match the sha256 stored with them"
        return None

    def _demo_mask(self, n: int, step: DemoStepLike, p: int, primitive: str) -> np.ndarray | None:
        key = (n, p, primitive)
        if self.literal or key not in self._mask_cache:
            mk = self._mask(step.depth[..., 0], primitive, f"demo {n}")
            if self.literal:
                return mk
            self._mask_cache[key] = mk
        return self._mask_cache[key]

    def _coord(self, i: int | None) -> dict | None:
        if i is None or i < 0:
            return None
        rot, row, col = unflat_index(i, self.px)
        x, y = pixel_to_world(row, col, self.px)
        return {"rot": rot, "row": row, "col": col, "x": float(x), "y": float(y)}

    def _demo_action(self, n: int, step: DemoStepLike, primitive: str) -> int:
        a = step.action
        if a.primitive != primitive:
            raise ValueError(f"demo {n} (seed {self.demos[n].seed}) returned a {a.primitive} step "
                             f"when asked for {primitive}")
        return a.validate(self.R, self.px).flat(self.px)

    # ------------------------------------------------------------------------- Alg. 1
    def act(self, obs: Observation) -> tuple[Action, dict]:
        """One SSR step -> (action, decision record). Raises DemoError if no demo has this step."""
        primitive = obs.primitive
        p = int(min(max(int(obs.progress), 1), 3))
        steps, skipped = [], []
        for n, demo in enumerate(self.demos):
            try:
                steps.append((n, demo.step_at(p, primitive)))
            except ValueError as err:
                skipped.append({"demo_index": n, "seed": int(demo.seed), "reason": str(err)})
        if not steps:
            tasks = sorted({str(d.task) for d in self.demos})
            raise DemoError(
                f"no demo of task {'/'.join(tasks)} has a {primitive} step at progress {p} "
                f"(observed {obs.progress}): " + "; ".join(f"seed {s['seed']}: {s['reason']}" for s in skipped))
        a_d = np.array([self._demo_action(n, s, primitive) for n, s in steps], dtype=np.int64)
        notes = []
        valid_l = self._mask(obs.height, primitive, "live")
        if valid_l is None and self.masks:
            notes.append("live mask empty: all actions allowed")
        valid_d = []
        for n, s in steps:
            mk = self._demo_mask(n, s, p, primitive)
            if mk is None:
                if self.masks:
                    notes.append(f"demo {n} mask empty: all actions allowed")
                mk = np.ones(self.A, dtype=bool)
            valid_d.append(mk)
        valid_d = np.stack(valid_d)                                   # (N, A)
        if self.rematch_rotations == "demo_action":   # the original's re-match: a_d's rotation only
            valid_d = same_rotation(valid_d, a_d, self.px * self.px)

        # the embedders that take part (drop_unstack_grasp leaves the unstack policy out of grasps)
        active = [m for m, out in enumerate(self._no_grasp) if not (out and primitive == "grasp")]
        stats = {"cache_hits": 0, "disk_hits": 0, "demo_embeds": 0}
        t0 = time.perf_counter()
        # Alg. 1 as written embeds the live frame inside the PDP loop (line 6): N times per policy.
        n_live = len(steps) if self.literal else 1
        H_l = [ASEMap([self._embed(m, obs.color, obs.depth, primitive) for _ in range(n_live)][-1])
               for m in active]                                        # M maps (A, D_m)
        t1 = time.perf_counter()
        H_d = [[self._demo_ase(m, n, s, p, primitive, stats) for n, s in steps]
               for m in active]                                        # M x N maps (A, D_m)
        t2 = time.perf_counter()
        corr = f_corr_maps(H_d, a_d, H_l, self.xy, self.mode, valid_d, valid_l, ccd_reference=self.ccd_reference,
                           smooth_sigma_px=self.smooth_sigma_px, grid=(self.R, self.px, self.px), exact=self.exact)
        res = {k: getattr(corr, k) for k in ("a_l", "a_rematch", "l2cd", "ccd", "delta")}
        m_best, n_best, n_tied = select_pair_ties(res["delta"], self.tie_break, res["l2cd"],
                                                  CCD_QUANTUM_M if self.mode == "ccd" else None)
        t3 = time.perf_counter()

        a_l = int(res["a_l"][m_best, n_best])
        action = Action(primitive, *unflat_index(a_l, self.px)).validate(self.R, self.px)
        decision = self._record(obs, p, primitive, steps, skipped, a_d, res, (m_best, n_best, n_tied), notes, stats,
                                {"embed_live_s": t1 - t0, "embed_demo_s": t2 - t1, "match_s": t3 - t2}, active)
        self.step_count += 1
        return action, decision

    def _record(self, obs, p, primitive, steps, skipped, a_d, res, best, notes, stats, timings, active) -> dict:
        """The decision record; its policy index m (``C``, ``chosen_pair``, ``pairs``) counts the
        ``active`` embedders only: a dropped one is not in the record's ``policies``."""
        M, N = res["delta"].shape
        embedders = [self.embedders[m] for m in active]
        m_best, n_best, n_tied = best
        pairs = []

        def px_of(i) -> list[int]:
            return list(unflat_index(int(i), self.px)[1:])

        for m in range(M):
            for j, (n, s) in enumerate(steps):
                ar = int(res["a_rematch"][m, j])
                pairs.append({
                    "policy": embedders[m].name, "demo": j, "demo_seed": int(self.demos[n].seed),
                    "demo_color": s.color, "a_d_px": px_of(a_d[j]), "a_l_px": px_of(res["a_l"][m, j]),
                    "a_rematch_px": px_of(ar) if ar >= 0 else None,
                    "l2cd": float(res["l2cd"][m, j]),
                    "ccd": None if self.mode == "l2cd" else float(res["ccd"][m, j]),
                    "delta": float(res["delta"][m, j]),
                })
        options = {"mode": self.mode, "ccd_reference": self.ccd_reference, "smooth_sigma_px": self.smooth_sigma_px,
                   "literal": self.literal, "place_dilation_m": self.place_dilation_m, "masks": self.masks,
                   "tie_break": self.tie_break}
        if self._record_switches:   # the effective values (original_code resolved)
            options.update(original_code=self.original_code, demo_history=self.demo_history,
                           drop_unstack_grasp=self.drop_unstack_grasp, rematch_rotations=self.rematch_rotations,
                           dropped_policies=[self.embedders[m].name for m in range(len(self.embedders))
                                             if m not in active])
        return {
            "method": self.method, "primitive": primitive, "progress": p,
            "progress_observed": int(obs.progress), "step": self.step_count,
            "policies": [e.name for e in embedders],
            "policy_sha256": [str(e.sha256) for e in embedders],
            "demos": [int(self.demos[n].seed) for n, _ in steps],
            "skipped_demos": skipped,
            "C": res["delta"], "A": res["a_l"], "l2cd": res["l2cd"], "ccd": res["ccd"],
            "chosen": m_best * N + n_best, "chosen_pair": [m_best, n_best], "n_tied": n_tied,
            "a_d": self._coord(int(a_d[n_best])),
            "a_l": self._coord(int(res["a_l"][m_best, n_best])),
            "a_rematch": self._coord(int(res["a_rematch"][m_best, n_best])),
            "options": options, "notes": notes, "timings": timings,
            "cache_hits": stats["cache_hits"], "cache_disk_hits": stats["disk_hits"],
            "demo_embeds": stats["demo_embeds"], "pairs": pairs,
        }
