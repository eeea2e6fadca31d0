"""The fast distance path (ssr.methods.see_spot_run.correspond.near_argmin) against the float64 reference, to the
last quantum: same argmin, same distance bits, on random, tie-heavy and near-duplicate maps."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from ssr.core.geometry import action_xy
from ssr.methods.see_spot_run.correspond import ASEMap, _argmin, f_corr_batched, f_corr_maps, near_argmin, sq_dists

R, PX = 4, 16
A = R * PX * PX


def _maps(kind: str, gen: torch.Generator, shape: tuple[int, ...], D: int = 64) -> torch.Tensor:
    if kind == "random":
        return torch.randn(*shape, D, generator=gen).relu_()
    if kind == "ties":          # few distinct rows on a coarse lattice: many exact ties
        base = (torch.randn(12, D, generator=gen).relu_() * 4).round_() / 4
        return base[torch.randint(12, shape, generator=gen)]
    if kind == "near":          # copies of one map with float32-noise perturbations
        base = torch.randn(shape[-1], D, generator=gen).relu_()
        return base + 1e-7 * torch.randn(*shape, D, generator=gen)
    if kind == "zeros":         # post-ReLU maps with many all-zero rows
        H = torch.randn(*shape, D, generator=gen).relu_()
        return H * (torch.rand(*shape, 1, generator=gen) < 0.2)
    raise ValueError(kind)


@pytest.mark.parametrize("kind", ["random", "ties", "near", "zeros"])
@pytest.mark.parametrize("masked", [False, True])
def test_near_argmin_equals_the_float64_reference_bit_for_bit(kind, masked):
    gen = torch.Generator().manual_seed(["random", "ties", "near", "zeros"].index(kind) * 2 + masked)
    for _ in range(20):
        H = _maps(kind, gen, (A,))
        h = H[int(torch.randint(A, (1,), generator=gen))].clone() if kind != "random" else _maps(kind, gen, (1,))[0]
        valid = (torch.rand(A, generator=gen) < 0.6) if masked else None
        i_ref, d_ref = _argmin(sq_dists(H, h), valid, "live")
        i, d = near_argmin(ASEMap(H), h, valid, "live")
        assert i == i_ref
        assert d.dtype == torch.float64 and d.item() == d_ref.item()


@pytest.mark.parametrize("kind", ["random", "ties", "near"])
@pytest.mark.parametrize("mode", ["ccd", "l2cd"])
def test_batched_fast_path_equals_the_exact_maps(kind, mode):
    gen = torch.Generator().manual_seed(7)
    rng = np.random.default_rng(3)
    xy = action_xy(R, PX)
    for _ in range(5):
        H_d, H_l = _maps(kind, gen, (3, 2, A)), _maps(kind, gen, (3, A))
        a_d = rng.integers(A, size=2)
        valid_d = torch.from_numpy(rng.random((2, A)) < 0.7)
        valid_l = torch.from_numpy(rng.random(A) < 0.7)
        fast = f_corr_batched(H_d, a_d, H_l, xy, mode, valid_d, valid_l)
        exact = f_corr_batched(H_d, a_d, H_l, xy, mode, valid_d, valid_l, exact=True)
        for key in ("a_l", "a_rematch", "l2cd", "ccd", "delta"):
            np.testing.assert_array_equal(getattr(fast, key), getattr(exact, key), err_msg=key)


def test_exact_subset_rescoring_matches_the_full_map():
    """The fast path re-scores candidates with sq_dists on a row subset: each row's float64 sum
    must not depend on how many rows are reduced together (or on the thread count)."""
    gen = torch.Generator().manual_seed(1)
    H, h = _maps("random", gen, (A,)), _maps("random", gen, (1,))[0]
    full = sq_dists(H, h)
    for k in (1, 2, 7, 16, 33, 500):
        idx = torch.randperm(A, generator=gen)[:k].sort().values
        assert torch.equal(sq_dists(H[idx], h), full[idx])


def test_f_corr_maps_rejects_mismatched_maps():
    gen = torch.Generator().manual_seed(2)
    H = _maps("random", gen, (A,))
    other = ASEMap(_maps("random", gen, (A,), D=32))
    xy = action_xy(R, PX)
    with pytest.raises(ValueError, match="every demo map must be"):
        f_corr_maps([[other]], np.array([0]), [ASEMap(H)], xy, "ccd")
    with pytest.raises(ValueError, match="M x N"):
        f_corr_maps([], np.array([0]), [ASEMap(H)], xy, "ccd")


def test_non_finite_maps_fall_back_to_the_reference_messages():
    H = torch.zeros(A, 8)
    H[3, 0] = float("nan")
    with pytest.raises(ValueError, match="NaN in the live distances"):
        near_argmin(ASEMap(H), torch.zeros(8), None, "live")
