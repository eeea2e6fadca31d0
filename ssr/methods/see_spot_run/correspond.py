"""f_corr, the correspondence step of See-SPOT-Run (paper Alg. 2), and its batched form.

Terms (paper Sec. B.2-B.3): an ASE map ``H`` is (A, D): one D-dim Action-State Embedding per
flattened action coordinate of one primitive, flat order (rot, row, col), A = R * px * px.
``xy`` is (A, 2), the metric (x, y) in metres of each action coordinate
(``ssr.core.geometry.action_xy``).

- L2CD: ``a_l = argmin_{a valid in live} ||h_d - H_l[a]||_2`` with ``h_d = H_d[a_d]``;
  its value is the L2 Consistency Distance (ASE units).
- CCD: ``h_l = H_l[a_l]``; ``a_rematch = argmin_{a valid in demo} ||H_d[a] - h_l||_2`` over all
  of A (every rotation, as in Alg. 2); the Cycle Consistency Distance is
  ``||xy[a_d] - xy[a_rematch]||_2`` in metres.

Options (off by default, see ``docs/original_protocol.md`` §6):
- ``ccd_reference="test_match"``: the original code's variant, CCD measured from ``xy[a_l]``
  (the test match) instead of ``xy[a_d]``.
- ``smooth_sigma_px > 0``: each squared-distance map is Gaussian-smoothed over (row, col) per
  rotation (scipy ``gaussian_filter``, mode "reflect", truncate 4) before its argmin; needs
  ``grid=(R, px, px)``. Masked actions take part in the smoothing with their real distances and
  are excluded only at the argmin. With smoothing, ``l2cd`` is the square root of the smoothed
  squared distance at ``a_l`` (the minimum of the map that was searched).

Determinism: distances are computed in float64, and every argmin runs on scores quantised to
``SCORE_RTOL`` of the map's largest finite value (a squared-distance map) or to ``CCD_QUANTUM_M``
(CCD scores, metres; the grid step is 7 mm on cpu, 2 mm on paper). Float32 ASEs that differ in the
last bits between thread counts then give the same argmin, and only genuinely equal scores tie.
Ties go to the lowest flat index (``torch.argmin`` returns the first minimum) within a map, and
to the first pair in (policy, demo) order across pairs (:func:`select_pair`, ``tie_break="first"``,
the original's ``np.argmin``); ``tie_break="l2cd"`` breaks exact CCD ties by the pairs' L2CD.
The reference (:func:`f_corr_full`) and batched (:func:`f_corr_batched`, :func:`f_corr_maps`)
forms run the same per-pair code on the same (A, D) views, so they agree bit for bit.

Speed (``python -m ssr.bench ssr``): the exact float64 map over all A actions is never built.
:func:`near_argmin` scores every action with one matmul in the ASEs' own dtype,
``||H||^2 - 2 H h + ||h||^2`` (row norms cached per :class:`ASEMap`), bounds that score's
rounding error rigorously, and recomputes in float64 (:func:`sq_dists`) only the actions that
could be the quantised minimum or set the quantisation scale (the map's maximum). The result is
the reference's, bit for bit (``tests/test_correspond.py`` checks random and tie-heavy maps).
"""
from __future__ import annotations

import math
import operator
from dataclasses import dataclass
from typing import Sequence

import numpy as np
import torch

from ssr.methods.see_spot_run.options import CCD_REFERENCES, TIE_BREAKS

MODES = ("l2cd", "ccd")
SCORE_RTOL = 1e-9          # distance maps are compared after rounding to this fraction of their max
CCD_QUANTUM_M = 1e-7       # CCD scores (metres) are compared after rounding to this

ArrayLike = torch.Tensor | np.ndarray


@dataclass(frozen=True)
class CorrResult:
    """One policy-demo pair's correspondence.

    a_l: chosen live action (flat index); a_rematch: the re-match of ``H_l[a_l]`` in the demo
    (None in l2cd mode); l2cd: ASE distance of the L2 match; ccd: metres (None in l2cd mode);
    delta: the pair's score, ``l2cd`` or ``ccd`` by mode (lower is better).
    """

    a_l: int
    a_rematch: int | None
    l2cd: float
    ccd: float | None
    delta: float


@dataclass(frozen=True)
class BatchedCorr:
    """All pairs of M policies x N demos, each (M, N).

    a_l, a_rematch: int64 flat indices (a_rematch = -1 in l2cd mode);
    l2cd (ASE units), ccd (metres; NaN in l2cd mode), delta: float64.
    """

    a_l: np.ndarray
    a_rematch: np.ndarray
    l2cd: np.ndarray
    ccd: np.ndarray
    delta: np.ndarray


def sq_dists(H: torch.Tensor, h: torch.Tensor) -> torch.Tensor:
    """Squared L2 distance from one vector to every row: H (A, D), h (D,) -> (A,) float64.

    The one distance kernel behind both f_corr forms, so their arithmetic is identical. float64
    so that the sum over D does not depend on how many threads split it.
    """
    diff = H.to(torch.float64) - h.to(torch.float64)
    diff.mul_(diff)
    return diff.sum(dim=-1)


class ASEMap:
    """One frame's ASEs for one primitive: ``H`` (A, D) contiguous, and its row norms ``norm``
    and squared row norms ``sqnorm`` (A,), float64 (computed in H's dtype), made once: a demo
    frame's map serves a whole trial."""

    __slots__ = ("H", "norm", "sqnorm")

    def __init__(self, H: torch.Tensor):
        if H.ndim != 2:
            raise ValueError(f"an ASE map is (A, D), got shape {tuple(H.shape)}")
        self.H = H.contiguous()
        self.sqnorm = torch.linalg.vector_norm(self.H, dim=1).square_().to(torch.float64)
        self.norm = self.sqnorm.sqrt()

    @property
    def shape(self) -> torch.Size:
        return self.H.shape


def quantise(d: torch.Tensor) -> torch.Tensor:
    """Round an (A,) float64 distance map to ``SCORE_RTOL`` of its largest finite value (inf
    stays inf), so that last-bit noise between thread counts cannot change the argmin."""
    finite = d[torch.isfinite(d)]
    scale = float(finite.abs().max()) if finite.numel() else 1.0
    return torch.round(d / (SCORE_RTOL * max(scale, 1e-300)))


# ----------------------------------------------------------------------------- validation
def _tensor(x: ArrayLike, name: str, ndim: int, shape_doc: str) -> torch.Tensor:
    t = x.detach() if isinstance(x, torch.Tensor) else torch.as_tensor(np.asarray(x))
    if t.ndim != ndim:
        raise ValueError(f"{name} must be {shape_doc}, got shape {tuple(t.shape)}")
    if not t.is_floating_point():
        raise TypeError(f"{name} must be a floating-point array, got dtype {t.dtype}")
    return t


def _common_dtype(H_d: torch.Tensor, H_l: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    dtype = torch.promote_types(H_d.dtype, H_l.dtype)
    if H_d.device != H_l.device:
        raise ValueError(f"H_d is on {H_d.device} but H_l is on {H_l.device}")
    return H_d.to(dtype), H_l.to(dtype)


def _xy(xy, A: int) -> np.ndarray:
    xy = np.asarray(xy, dtype=np.float64)
    if xy.shape != (A, 2):
        raise ValueError(f"xy must be (A, 2) = ({A}, 2) metric (x, y) per action, got shape {xy.shape}")
    if not np.isfinite(xy).all():
        raise ValueError("xy contains non-finite values")
    return xy


def _action(a, A: int, name: str) -> int:
    try:
        i = operator.index(a)
    except TypeError:
        raise TypeError(f"{name} must be an integer flat action index, got {a!r}") from None
    if not 0 <= i < A:
        raise ValueError(f"{name}={i} is out of range: valid flat indices are 0..{A - 1}")
    return i


def _mask(valid, shape: tuple[int, ...], name: str, device) -> torch.Tensor | None:
    if valid is None:
        return None
    v = valid.detach() if isinstance(valid, torch.Tensor) else torch.as_tensor(np.asarray(valid))
    if tuple(v.shape) != shape:
        raise ValueError(f"{name} must have shape {shape}, got {tuple(v.shape)}")
    if v.dtype != torch.bool:
        raise TypeError(f"{name} must be a boolean mask, got dtype {v.dtype}")
    return v.to(device)


def _require_any(v: torch.Tensor | None, side: str) -> None:
    if v is not None and not bool(v.any()):
        raise ValueError(f"the {side} mask leaves no valid action")


def _options(mode: str, ccd_reference: str, smooth_sigma_px: float, grid, A: int):
    if mode not in MODES:
        raise ValueError(f"unknown mode {mode!r}; valid: {', '.join(MODES)}")
    if ccd_reference not in CCD_REFERENCES:
        raise ValueError(f"unknown ccd_reference {ccd_reference!r}; valid: {', '.join(CCD_REFERENCES)}")
    sigma = float(smooth_sigma_px)
    if not (math.isfinite(sigma) and sigma >= 0):
        raise ValueError(f"smooth_sigma_px={smooth_sigma_px} must be finite and >= 0")
    if sigma > 0:
        if grid is None or len(grid) != 3:
            raise ValueError("smooth_sigma_px > 0 needs grid=(R, px, px)")
        grid = tuple(int(g) for g in grid)
        if math.prod(grid) != A:
            raise ValueError(f"grid={grid} has {math.prod(grid)} actions but the ASE maps have A={A}")
    return sigma, grid


# ----------------------------------------------------------------------------- per-pair core
def _smooth(d: torch.Tensor, sigma: float, grid) -> torch.Tensor:
    """Gaussian smoothing of an (A,) distance map over (row, col) within each rotation."""
    if sigma <= 0:
        return d
    from scipy.ndimage import gaussian_filter

    arr = d.cpu().numpy().reshape(grid)
    out = gaussian_filter(arr, sigma=(0.0, sigma, sigma), mode="reflect", truncate=4.0)
    return torch.from_numpy(np.ascontiguousarray(out).reshape(-1)).to(d.device)


def _argmin(d: torch.Tensor, valid: torch.Tensor | None, side: str) -> tuple[int, torch.Tensor]:
    """Lowest-index argmin of d (A,) over valid actions -> (index, d[index] as a 0-d tensor)."""
    if valid is not None:
        d = d.masked_fill(~valid, math.inf)
    if bool(torch.isnan(d).any()):
        raise ValueError(f"NaN in the {side} distances: the ASEs contain NaN")
    i = int(torch.argmin(quantise(d)))
    if valid is not None and not bool(valid[i]):
        raise ValueError(f"every valid {side} distance is infinite (ASE overflow)")
    return i, d[i]


_FAST_MAX_FRACTION = 0.25   # more candidates than this fraction of A: the exact map is cheaper


def near_argmin(M: ASEMap, h: torch.Tensor, valid: torch.Tensor | None, side: str) -> tuple[int, torch.Tensor]:
    """``_argmin(sq_dists(M.H, h), valid, side)``, bit for bit, without the full float64 map.

    The matmul score ``s = ||H_a||^2 - 2 H_a . h + ||h||^2`` in H's dtype differs from the exact
    squared distance by at most ``e_a = 2 (D + 2) u (||H_a|| + ||h||)^2`` (u: the dtype's unit
    roundoff plus float64's, which covers the reference's own rounding; a factor 2 of slack over
    the standard dot-product bound, valid for any summation order). The quantised argmin can
    only be an action with ``s_a - e_a <= min(s + e) + 2 q`` (q: an upper bound on the
    quantum), and the map's maximum, which sets the quantum, only one with
    ``s_a + e_a >= max(s - e)``; those few are recomputed exactly with :func:`sq_dists` and the
    reference's rule is applied to them.
    """
    H = M.H
    A, D = H.shape
    h = h.to(H.dtype)
    h64 = h.to(torch.float64)
    hn = float(h64 @ h64)
    s = (M.sqnorm - 2.0 * (H @ h).to(torch.float64)).add_(hn)
    if not bool(torch.isfinite(s).all()) or not math.isfinite(hn):
        return _argmin(sq_dists(H, h), valid, side)   # overflow or NaN: the reference's messages
    u = torch.finfo(H.dtype).eps / 2 + 2.0 ** -53
    err = (M.norm + math.sqrt(hn)).square_().mul_(2 * (D + 2) * u)
    lo, hi = s - err, s + err
    if valid is not None:
        lo_v, hi_v = lo[valid], hi[valid]
    else:
        lo_v, hi_v = lo, hi
    q_up = SCORE_RTOL * max(float(hi_v.max()), 1e-300)
    near_min = lo <= float(hi_v.min()) + 2 * q_up
    near_max = hi >= float(lo_v.max())
    if valid is not None:
        near_min &= valid
        near_max &= valid
    idx = torch.nonzero(near_min | near_max).squeeze(1)        # ascending flat indices
    if idx.numel() > _FAST_MAX_FRACTION * A:
        return _argmin(sq_dists(H, h), valid, side)
    exact = sq_dists(H[idx], h)                                  # bit-equal to the full map's entries
    scale = float(exact[near_max[idx]].max())
    mins = near_min[idx]
    qz = torch.round(exact[mins] / (SCORE_RTOL * max(scale, 1e-300)))
    j = int(torch.argmin(qz))                                   # first minimum = lowest flat index
    pos = torch.nonzero(mins).squeeze(1)[j]
    return int(idx[pos]), exact[pos]


def _metric(xy: np.ndarray, i: int, j: int) -> float:
    return math.hypot(xy[i, 0] - xy[j, 0], xy[i, 1] - xy[j, 1])


def _nearest(M: ASEMap, h: torch.Tensor, valid, side: str, sigma: float, grid, exact: bool):
    """(index, squared distance) of the quantised argmin of ``||M.H[a] - h||^2`` over valid a."""
    if sigma > 0 or exact:
        return _argmin(_smooth(sq_dists(M.H, h), sigma, grid), valid, side)
    return near_argmin(M, h, valid, side)


def _pair(H_d: ASEMap, a_d, H_l: ASEMap, xy, mode, valid_d, valid_l, ccd_reference, sigma, grid,
          exact: bool = False) -> CorrResult:
    """Alg. 2 on one validated pair: H_d, H_l (A, D) maps of one dtype; masks (A,) bool or None.
    ``exact`` builds the full float64 maps (the reference the fast path is tested against)."""
    a_l, d_min = _nearest(H_l, H_d.H[a_d], valid_l, "live", sigma, grid, exact)
    l2cd = float(torch.sqrt(d_min))
    if mode == "l2cd":
        return CorrResult(a_l=a_l, a_rematch=None, l2cd=l2cd, ccd=None, delta=l2cd)
    a_rematch, _ = _nearest(H_d, H_l.H[a_l], valid_d, "demo", sigma, grid, exact)
    ref = a_d if ccd_reference == "demo_action" else a_l
    ccd = _metric(xy, ref, a_rematch)
    return CorrResult(a_l=a_l, a_rematch=a_rematch, l2cd=l2cd, ccd=ccd, delta=ccd)


# ----------------------------------------------------------------------------- public API
def f_corr_full(H_d: ArrayLike, a_d: int, H_l: ArrayLike, xy, mode: str, valid_d=None, valid_l=None, *,
                ccd_reference: str = "demo_action", smooth_sigma_px: float = 0.0,
                grid: Sequence[int] | None = None, exact: bool = False) -> CorrResult:
    """Alg. 2 for one policy-demo pair, with the re-match and both distances.

    H_d, H_l: (A, D) demo and live ASEs (torch or numpy, floating; promoted to a common dtype).
    a_d: flat index of the target demo action. xy: (A, 2) metres. mode: "l2cd" or "ccd".
    valid_d, valid_l: optional (A,) bool masks; invalid actions are never a_rematch / a_l.
    exact: build the full float64 distance maps (the reference; the default gives the same result
    faster, see the module docstring).
    Raises ValueError on bad shapes, an empty mask (naming the side) or NaN distances.
    """
    H_d = _tensor(H_d, "H_d", 2, "(A, D)")
    H_l = _tensor(H_l, "H_l", 2, "(A, D)")
    if H_d.shape != H_l.shape:
        raise ValueError(f"H_d {tuple(H_d.shape)} and H_l {tuple(H_l.shape)} must both be (A, D)")
    H_d, H_l = _common_dtype(H_d, H_l)
    A = H_d.shape[0]
    sigma, grid = _options(mode, ccd_reference, smooth_sigma_px, grid, A)
    a_d = _action(a_d, A, "a_d")
    xy = _xy(xy, A)
    valid_d = _mask(valid_d, (A,), "valid_d", H_d.device)
    valid_l = _mask(valid_l, (A,), "valid_l", H_d.device)
    _require_any(valid_l, "live")
    if mode == "ccd":
        _require_any(valid_d, "demo")
    return _pair(ASEMap(H_d), a_d, ASEMap(H_l), xy, mode, valid_d, valid_l, ccd_reference, sigma, grid, exact)


def f_corr(H_d: ArrayLike, a_d: int, H_l: ArrayLike, xy, mode: str, valid_d=None, valid_l=None, *,
           ccd_reference: str = "demo_action", smooth_sigma_px: float = 0.0,
           grid: Sequence[int] | None = None) -> tuple[int, float]:
    """The correspondence contract (docs/architecture.md): -> (a_l, delta). See :func:`f_corr_full` for
    the arguments."""
    r = f_corr_full(H_d, a_d, H_l, xy, mode, valid_d, valid_l, ccd_reference=ccd_reference,
                    smooth_sigma_px=smooth_sigma_px, grid=grid)
    return r.a_l, r.delta


def f_corr_batched(H_d: ArrayLike, a_d, H_l: ArrayLike, xy, mode: str, valid_d=None, valid_l=None, *,
                   ccd_reference: str = "demo_action", smooth_sigma_px: float = 0.0,
                   grid: Sequence[int] | None = None, exact: bool = False) -> BatchedCorr:
    """f_corr for every pair of M policies x N demos, equal bit for bit to f_corr_full per pair.

    H_d: (M, N, A, D) demo ASEs (policy m on demo n's frame); a_d: (N,) flat demo actions;
    H_l: (M, A, D) live ASEs; xy: (A, 2) metres; valid_d: (N, A) bool or None (per demo frame);
    valid_l: (A,) bool or None (live frame). Options as in :func:`f_corr_full`.
    """
    H_d = _tensor(H_d, "H_d", 4, "(M, N, A, D)")
    H_l = _tensor(H_l, "H_l", 3, "(M, A, D)")
    M, N, A, D = H_d.shape
    if tuple(H_l.shape) != (M, A, D):
        raise ValueError(f"H_l must be (M, A, D) = {(M, A, D)} to match H_d {tuple(H_d.shape)}, "
                         f"got {tuple(H_l.shape)}")
    H_d, H_l = _common_dtype(H_d, H_l)
    return f_corr_maps([[ASEMap(H_d[m, n]) for n in range(N)] for m in range(M)], a_d,
                       [ASEMap(H_l[m]) for m in range(M)], xy, mode, valid_d, valid_l,
                       ccd_reference=ccd_reference, smooth_sigma_px=smooth_sigma_px, grid=grid, exact=exact)


def f_corr_maps(demo_maps: Sequence[Sequence[ASEMap]], a_d, live_maps: Sequence[ASEMap], xy, mode: str,
                valid_d=None, valid_l=None, *, ccd_reference: str = "demo_action", smooth_sigma_px: float = 0.0,
                grid: Sequence[int] | None = None, exact: bool = False) -> BatchedCorr:
    """:func:`f_corr_batched` on prepared maps: ``demo_maps[m][n]`` and ``live_maps[m]`` are
    :class:`ASEMap` (A, D_m) of one dtype per policy (policies may differ in D), so a caller can
    keep the demo maps and their norms for a whole trial. Other arguments as f_corr_batched."""
    M = len(live_maps)
    if M == 0 or len(demo_maps) != M or len({len(row) for row in demo_maps}) != 1 or not demo_maps[0]:
        raise ValueError(f"demo_maps must be M x N = {M} x N (N >= 1) maps, one row per live map")
    N = len(demo_maps[0])
    A = live_maps[0].shape[0]
    for m in range(M):
        shape, dtype = live_maps[m].shape, live_maps[m].H.dtype
        if shape[0] != A or any(dm.shape != shape or dm.H.dtype != dtype for dm in demo_maps[m]):
            raise ValueError(f"policy {m}: every demo map must be {tuple(shape)} {dtype} like its live map "
                             f"(A = {A} for every policy)")
    device = live_maps[0].H.device
    sigma, grid = _options(mode, ccd_reference, smooth_sigma_px, grid, A)
    a_d = np.asarray(a_d)
    if a_d.shape != (N,):
        raise ValueError(f"a_d must be (N,) = ({N},) flat demo actions, got shape {a_d.shape}")
    a_ds = [_action(a, A, f"a_d[{n}]") for n, a in enumerate(a_d.tolist())]
    xy = _xy(xy, A)
    valid_d = _mask(valid_d, (N, A), "valid_d", device)
    valid_l = _mask(valid_l, (A,), "valid_l", device)
    _require_any(valid_l, "live")
    if mode == "ccd" and valid_d is not None:
        for n in range(N):
            _require_any(valid_d[n], f"demo (demo {n})")
    out = {k: np.zeros((M, N), dtype=np.float64) for k in ("l2cd", "ccd", "delta")}
    a_l = np.zeros((M, N), dtype=np.int64)
    a_rematch = np.full((M, N), -1, dtype=np.int64)
    for m in range(M):
        for n in range(N):
            vd = None if valid_d is None else valid_d[n]
            r = _pair(demo_maps[m][n], a_ds[n], live_maps[m], xy, mode, vd, valid_l, ccd_reference, sigma, grid,
                      exact)
            a_l[m, n], out["l2cd"][m, n], out["delta"][m, n] = r.a_l, r.l2cd, r.delta
            out["ccd"][m, n] = np.nan if r.ccd is None else r.ccd
            if r.a_rematch is not None:
                a_rematch[m, n] = r.a_rematch
    return BatchedCorr(a_l=a_l, a_rematch=a_rematch, **out)


def same_rotation(valid_d: np.ndarray, a_d: np.ndarray, plane: int) -> np.ndarray:
    """(N, A) demo masks limited to each demo action's own rotation (the original code's re-match
    searched the demo map at a_d's rotation only). a_d: (N,) flat actions; plane: px * px."""
    rot = np.arange(valid_d.shape[1]) // plane
    return valid_d & (rot[None, :] == (np.asarray(a_d) // plane)[:, None])


def select_pair(C, tie_break: str = "first", secondary=None, quantum: float | None = None
                ) -> tuple[int, int]:
    """Alg. 1 line 11: (m, n) = argmin of the (M, N) score matrix C. See :func:`select_pair_ties`."""
    m, n, _ = select_pair_ties(C, tie_break, secondary, quantum)
    return m, n


def select_pair_ties(C, tie_break: str = "first", secondary=None, quantum: float | None = None
                     ) -> tuple[int, int, int]:
    """(m, n, n_tied): the best pair of the (M, N) score matrix C and how many pairs tie at its min.

    Scores are compared after rounding to ``quantum`` (default: ``SCORE_RTOL`` of the largest
    score). tie_break "first": the first tied pair in row-major (policy, then demo) order (the
    original's np.argmin); "l2cd": the tied pair with the smallest ``secondary`` (M, N) score
    (the pairs' L2CD), then the first. NaN raises ValueError.
    """
    C = np.asarray(C, dtype=np.float64)
    if C.ndim != 2 or C.size == 0:
        raise ValueError(f"C must be a non-empty (M, N) matrix, got shape {C.shape}")
    if np.isnan(C).any():
        raise ValueError("C contains NaN")
    if tie_break not in TIE_BREAKS:
        raise ValueError(f"unknown tie_break {tie_break!r}; valid: {', '.join(TIE_BREAKS)}")
    if quantum is None:
        finite = C[np.isfinite(C)]
        quantum = SCORE_RTOL * max(float(np.abs(finite).max()) if finite.size else 1.0, 1e-300)
    Cq = np.round(C / quantum).ravel()
    tied = np.flatnonzero(Cq == Cq.min())
    best = int(tied[0])
    if tie_break == "l2cd" and len(tied) > 1:
        if secondary is None:
            raise ValueError('tie_break="l2cd" needs the secondary (M, N) L2CD matrix')
        sec = np.asarray(secondary, dtype=np.float64).ravel()
        if sec.shape != Cq.shape or np.isnan(sec[tied]).any():
            raise ValueError(f"secondary must be a finite (M, N) = {C.shape} matrix")
        sq = quantise(torch.from_numpy(sec[tied].copy())).numpy()
        best = int(tied[int(np.argmin(sq))])
    m, n = divmod(best, C.shape[1])
    return m, n, int(len(tied))
