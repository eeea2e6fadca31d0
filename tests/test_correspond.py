"""f_corr (Alg. 2): against a brute-force loop, planted matches, CCD vs L2CD, masks, options,
and the batched form agreeing bit for bit with the per-pair reference."""
from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from ssr.core.geometry import action_xy, flat_index
from ssr.methods.see_spot_run.correspond import f_corr, f_corr_batched, f_corr_full, select_pair, sq_dists

torch.set_num_threads(1)


def brute(H_d, a_d, H_l, xy, mode, valid_d=None, valid_l=None, ref="demo_action"):
    """Alg. 2 with explicit loops and np.linalg.norm; strict '<' keeps the lowest index on ties."""
    H_d, H_l = np.asarray(H_d, np.float64), np.asarray(H_l, np.float64)
    h_d = H_d[a_d]
    a_l, l2 = None, math.inf
    for a in range(len(H_l)):
        if valid_l is not None and not valid_l[a]:
            continue
        d = np.linalg.norm(h_d - H_l[a])
        if d < l2:
            a_l, l2 = a, d
    if mode == "l2cd":
        return a_l, None, l2, None
    h_l = H_l[a_l]
    a_r, best = None, math.inf
    for a in range(len(H_d)):
        if valid_d is not None and not valid_d[a]:
            continue
        d = np.linalg.norm(H_d[a] - h_l)
        if d < best:
            a_r, best = a, d
    start = a_d if ref == "demo_action" else a_l
    return a_l, a_r, l2, float(np.linalg.norm(xy[start] - xy[a_r]))


@pytest.mark.parametrize("mode", ["l2cd", "ccd"])
@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("masked", [False, True])
def test_matches_bruteforce_on_random_ases(mode, seed, masked):
    rng = np.random.default_rng(seed)
    R, px, D = 2, 5, 6
    A = R * px * px
    xy = action_xy(R, px)
    H_d, H_l = rng.normal(size=(A, D)), rng.normal(size=(A, D))
    vd = rng.random(A) < 0.6 if masked else None
    vl = rng.random(A) < 0.6 if masked else None
    a_d = int(rng.integers(A))
    want = brute(H_d, a_d, H_l, xy, mode, vd, vl)
    got = f_corr_full(H_d, a_d, H_l, xy, mode, vd, vl)
    assert (got.a_l, got.a_rematch) == want[:2]
    assert got.l2cd == pytest.approx(want[2], rel=1e-12)
    if mode == "ccd":
        assert got.ccd == pytest.approx(want[3], abs=1e-12)
        assert got.delta == got.ccd
    else:
        assert got.ccd is None and got.delta == got.l2cd
    assert f_corr(torch.from_numpy(H_d), a_d, torch.from_numpy(H_l), xy, mode, vd, vl) == (got.a_l, got.delta)


def _planted(rng, A, D, a_d, a_star, noise):
    H_d = rng.normal(size=(A, D)).astype(np.float32)
    H_l = rng.normal(size=(A, D)).astype(np.float32)
    H_l[a_star] = H_d[a_d] + noise * rng.normal(size=D).astype(np.float32)
    return H_d, H_l


def test_planted_action_found_by_l2cd_and_ccd():
    rng = np.random.default_rng(3)
    R, px, D = 4, 8, 16
    A = R * px * px
    xy = action_xy(R, px)
    a_d, a_star = flat_index(1, 2, 6, px), flat_index(3, 5, 1, px)
    H_d, H_l = _planted(rng, A, D, a_d, a_star, 1e-3)
    a_l, l2 = f_corr(H_d, a_d, H_l, xy, "l2cd")
    assert a_l == a_star and l2 < 0.01
    r = f_corr_full(H_d, a_d, H_l, xy, "ccd")
    assert r.a_l == a_star and r.a_rematch == a_d and r.ccd == 0.0 and r.delta == 0.0


def test_ccd_rejects_spurious_l2_match():
    """Pair 0's L2 nearest neighbour is a distractor whose re-match lands far from a_d; pair 1's
    match is slightly worse in L2 but cycles back to a_d. CCD prefers pair 1, L2CD pair 0."""
    rng = np.random.default_rng(4)
    R, px, D = 1, 8, 4
    A = R * px * px
    xy = action_xy(R, px)
    a_d = flat_index(0, 2, 2, px)
    a_far, a_x, a_good = flat_index(0, 7, 7, px), flat_index(0, 6, 1, px), flat_index(0, 3, 5, px)
    H_d = (10 + rng.normal(size=(2, 1, A, D))).astype(np.float32)   # background far from planted ones
    H_l = (10 + rng.normal(size=(2, A, D))).astype(np.float32)
    v0, v1 = np.array([1, 0, 0, 0], np.float32), np.array([0, 1, 0, 0], np.float32)
    e = np.array([0, 0, 0.01, 0], np.float32)
    H_d[0, 0, a_d], H_l[0, a_x], H_d[0, 0, a_far] = v0, v0 + e, v0 + e   # spurious: rematch at a_far
    H_d[1, 0, a_d], H_l[1, a_good] = v1, v1 + 5 * e                    # consistent, L2 0.05
    ccd = f_corr_batched(H_d, [a_d], H_l, xy, "ccd")
    assert ccd.a_l[:, 0].tolist() == [a_x, a_good]
    assert ccd.a_rematch[:, 0].tolist() == [a_far, a_d]
    assert ccd.ccd[0, 0] == pytest.approx(math.dist(xy[a_d], xy[a_far])) and ccd.ccd[0, 0] > 0.3
    assert ccd.ccd[1, 0] == 0.0
    assert select_pair(ccd.delta) == (1, 0)
    l2 = f_corr_batched(H_d, [a_d], H_l, xy, "l2cd")
    assert l2.l2cd[0, 0] < l2.l2cd[1, 0]
    assert select_pair(l2.delta) == (0, 0) and l2.a_l[0, 0] == a_x
    assert (l2.a_rematch == -1).all() and np.isnan(l2.ccd).all()


def test_masks_exclude_invalid_actions_on_both_sides():
    rng = np.random.default_rng(5)
    R, px, D = 2, 6, 8
    A = R * px * px
    xy = action_xy(R, px)
    a_d, a_star = 3, 40
    H_d, H_l = _planted(rng, A, D, a_d, a_star, 0.0)
    valid_l = np.ones(A, bool)
    valid_l[a_star] = False
    r = f_corr_full(H_d, a_d, H_l, xy, "ccd", valid_l=valid_l)
    want = brute(H_d, a_d, H_l, xy, "ccd", None, valid_l)
    assert r.a_l != a_star and (r.a_l, r.a_rematch) == want[:2]
    # demo side: the exact re-match a_d is forbidden, so the re-match moves elsewhere
    valid_d = np.ones(A, bool)
    valid_d[a_d] = False
    r = f_corr_full(H_d, a_d, H_l, xy, "ccd", valid_d=valid_d)
    want = brute(H_d, a_d, H_l, xy, "ccd", valid_d, None)
    assert r.a_l == a_star and r.a_rematch != a_d and r.a_rematch == want[1]
    assert valid_d[r.a_rematch] and r.ccd == pytest.approx(want[3])


def test_empty_masks_raise_naming_the_side():
    A, D = 8, 3
    H = np.zeros((A, D), np.float32)
    xy = np.zeros((A, 2))
    with pytest.raises(ValueError, match="live"):
        f_corr(H, 0, H, xy, "l2cd", valid_l=np.zeros(A, bool))
    with pytest.raises(ValueError, match="demo"):
        f_corr(H, 0, H, xy, "ccd", valid_d=np.zeros(A, bool))
    with pytest.raises(ValueError, match="demo 1"):
        f_corr_batched(np.zeros((1, 2, A, D)), [0, 0], np.zeros((1, A, D)), xy, "ccd",
                       valid_d=np.array([[True] * A, [False] * A]))


def test_test_match_reference_measures_from_the_live_match():
    rng = np.random.default_rng(6)
    R, px, D = 1, 8, 8
    A = R * px * px
    xy = action_xy(R, px)
    a_d, a_star = flat_index(0, 1, 1, px), flat_index(0, 6, 4, px)
    H_d, H_l = _planted(rng, A, D, a_d, a_star, 0.0)
    demo = f_corr_full(H_d, a_d, H_l, xy, "ccd")
    test = f_corr_full(H_d, a_d, H_l, xy, "ccd", ccd_reference="test_match")
    assert demo.a_rematch == test.a_rematch == a_d and demo.ccd == 0.0
    assert test.ccd == pytest.approx(math.dist(xy[a_star], xy[a_d])) and test.ccd > 0.2
    assert test.ccd == pytest.approx(brute(H_d, a_d, H_l, xy, "ccd", ref="test_match")[3])
    with pytest.raises(ValueError, match="ccd_reference"):
        f_corr(H_d, a_d, H_l, xy, "ccd", ccd_reference="demo")


def test_smoothing_prefers_a_broad_basin_over_an_isolated_minimum():
    R, px = 1, 16
    A = R * px * px
    sq = np.full((px, px), 10.0)
    sq[3, 3] = 0.0                    # isolated exact match
    sq[8:13, 8:13] = 0.5              # broad basin of good matches around (10, 10)
    H_l = np.sqrt(sq).reshape(A, 1).astype(np.float32)
    H_d = np.zeros((A, 1), np.float32)
    xy = action_xy(R, px)
    a0, d0 = f_corr(H_d, 0, H_l, xy, "l2cd")
    a1, d1 = f_corr(H_d, 0, H_l, xy, "l2cd", smooth_sigma_px=1.5, grid=(R, px, px))
    assert (a0, d0) == (flat_index(0, 3, 3, px), 0.0)
    assert a1 == flat_index(0, 10, 10, px) and 0.5 ** 0.5 < d1 < 10 ** 0.5
    with pytest.raises(ValueError, match="grid"):
        f_corr(H_d, 0, H_l, xy, "l2cd", smooth_sigma_px=1.5)


def _batched_case(seed, M, N, R, px, D, integer, masked):
    g = np.random.default_rng(seed)
    A = R * px * px
    if integer:   # few distinct values -> many exact ties
        H_d = g.integers(0, 3, size=(M, N, A, D)).astype(np.float32)
        H_l = g.integers(0, 3, size=(M, A, D)).astype(np.float32)
    else:
        H_d = g.normal(size=(M, N, A, D)).astype(np.float32)
        H_l = g.normal(size=(M, A, D)).astype(np.float32)
    a_d = g.integers(A, size=N)
    vd = (g.random((N, A)) < 0.7) if masked else None
    vl = (g.random(A) < 0.7) if masked else None
    return torch.from_numpy(H_d), a_d, torch.from_numpy(H_l), action_xy(R, px), vd, vl


@pytest.mark.parametrize("mode,ref,sigma", [("l2cd", "demo_action", 0.0), ("ccd", "demo_action", 0.0),
                                            ("ccd", "test_match", 0.0), ("ccd", "demo_action", 1.0),
                                            ("l2cd", "demo_action", 1.0)])
@pytest.mark.parametrize("integer,masked", [(True, True), (True, False), (False, True)])
def test_batched_equals_reference_exactly(mode, ref, sigma, integer, masked):
    M, N, R, px = 2, 3, 4, 8
    D = 5 if integer else 64
    H_d, a_d, H_l, xy, vd, vl = _batched_case(7, M, N, R, px, D, integer, masked)
    opts = dict(ccd_reference=ref, smooth_sigma_px=sigma, grid=(R, px, px))
    b = f_corr_batched(H_d, a_d, H_l, xy, mode, vd, vl, **opts)
    for m in range(M):
        for n in range(N):
            r = f_corr_full(H_d[m, n], int(a_d[n]), H_l[m], xy, mode, None if vd is None else vd[n], vl, **opts)
            assert b.a_l[m, n] == r.a_l
            assert b.a_rematch[m, n] == (-1 if r.a_rematch is None else r.a_rematch)
            for k in ("l2cd", "ccd", "delta"):
                got = torch.from_numpy(getattr(b, k)[m, n:n + 1])
                v = getattr(r, k)
                want = torch.tensor([math.nan if v is None else v], dtype=torch.float64)
                assert torch.equal(got, want) or (v is None and torch.isnan(got).all())
            if integer and sigma == 0.0 and ref == "demo_action":   # ties resolve to the lowest index
                want = brute(H_d[m, n].numpy(), int(a_d[n]), H_l[m].numpy(), xy, mode,
                             None if vd is None else vd[n], vl)
                assert (r.a_l, r.a_rematch) == want[:2]


def test_ties_go_to_the_lowest_index():
    A, D = 12, 2
    H = np.zeros((A, D), np.float32)
    xy = action_xy(3, 2)
    assert f_corr_full(H, 5, H, xy, "ccd").a_l == 0
    valid = np.zeros(A, bool)
    valid[[4, 9]] = True
    r = f_corr_full(H, 5, H, xy, "ccd", valid_d=valid, valid_l=valid)
    assert (r.a_l, r.a_rematch) == (4, 4)


def test_sq_dists_is_the_squared_norm():
    g = torch.Generator().manual_seed(0)
    H, h = torch.rand(50, 7, generator=g, dtype=torch.float64), torch.rand(7, generator=g, dtype=torch.float64)
    assert torch.allclose(sq_dists(H, h), ((H - h) ** 2).sum(-1), rtol=0, atol=1e-15)


def test_select_pair_ties_and_errors():
    assert select_pair([[2.0, 1.0], [1.0, 3.0]]) == (0, 1)
    assert select_pair(np.zeros((3, 2))) == (0, 0)
    assert select_pair([[5.0, 4.0, 3.0], [2.0, 9.0, 2.0]]) == (1, 0)
    with pytest.raises(ValueError, match="NaN"):
        select_pair([[0.0, math.nan]])
    with pytest.raises(ValueError, match="M, N"):
        select_pair([1.0, 2.0])


def test_shape_and_argument_errors_are_clear():
    A, D = 8, 3
    H = np.zeros((A, D), np.float32)
    xy = np.zeros((A, 2))
    with pytest.raises(ValueError, match=r"H_d must be \(A, D\)"):
        f_corr(np.zeros(A), 0, H, xy, "ccd")
    with pytest.raises(ValueError, match="must both be"):
        f_corr(H, 0, np.zeros((A + 1, D)), xy, "ccd")
    with pytest.raises(ValueError, match="out of range"):
        f_corr(H, A, H, xy, "ccd")
    with pytest.raises(ValueError, match="xy"):
        f_corr(H, 0, H, np.zeros((A, 3)), "ccd")
    with pytest.raises(ValueError, match="mode"):
        f_corr(H, 0, H, xy, "l1")
    with pytest.raises(ValueError, match="valid_l"):
        f_corr(H, 0, H, xy, "ccd", valid_l=np.ones(A - 1, bool))
    with pytest.raises(TypeError, match="boolean"):
        f_corr(H, 0, H, xy, "ccd", valid_l=np.ones(A))
    with pytest.raises(ValueError, match="NaN"):
        f_corr(H, 0, np.full((A, D), np.nan, np.float32), xy, "l2cd")
    with pytest.raises(ValueError, match=r"H_l must be \(M, A, D\)"):
        f_corr_batched(np.zeros((2, 1, A, D)), [0], np.zeros((1, A, D)), xy, "ccd")
    with pytest.raises(ValueError, match=r"a_d must be \(N,\)"):
        f_corr_batched(np.zeros((1, 2, A, D)), [0], np.zeros((1, A, D)), xy, "ccd")


def test_batched_runs_at_full_size_and_matches_the_reference():
    """A = 8 * 64 * 64, D = 64, M = 3, N = 2 (the cpu profile's shapes); its speed is a figure
    (``python -m ssr.bench ssr``), not a test."""
    R, px, D, M, N = 8, 64, 64, 3, 2
    g = torch.Generator().manual_seed(1)
    H_d, H_l = torch.rand(M, N, R * px * px, D, generator=g), torch.rand(M, R * px * px, D, generator=g)
    b = f_corr_batched(H_d, [5, 7], H_l, action_xy(R, px), "ccd")
    assert b.a_l.shape == (M, N) and (b.a_rematch >= 0).all()
    r = f_corr_full(H_d[2, 1], 7, H_l[2], action_xy(R, px), "ccd")
    assert (r.a_l, r.a_rematch, r.ccd) == (b.a_l[2, 1], b.a_rematch[2, 1], b.ccd[2, 1])


def test_select_pair_ties_counts_and_breaks_by_l2cd():
    from ssr.methods.see_spot_run.correspond import select_pair_ties
    C = np.array([[0.014, 0.0], [0.0, 0.007]])
    L2 = np.array([[0.5, 0.9], [0.3, 0.1]])
    assert select_pair_ties(C) == (0, 1, 2)                       # first tied pair, row-major
    assert select_pair_ties(C, "l2cd", L2) == (1, 0, 2)           # tied pairs (0,1), (1,0): L2 0.9 vs 0.3
    assert select_pair_ties(np.array([[0.2, 0.1]]), "l2cd", np.array([[0.0, 9.0]])) == (0, 1, 1)
    # scores equal up to float noise far below the quantum tie; a real difference does not
    assert select_pair_ties(np.array([[0.0070000001, 0.007]]), quantum=1e-7)[2] == 2
    assert select_pair_ties(np.array([[0.0071, 0.007]]), quantum=1e-7) == (0, 1, 1)
    with pytest.raises(ValueError, match="secondary"):
        select_pair_ties(C, "l2cd")


def test_distances_are_float64_and_argmin_ignores_float64_noise():
    from ssr.methods.see_spot_run.correspond import quantise, sq_dists
    H = torch.tensor([[1.0, 2.0], [3.0, 4.0]], dtype=torch.float32)
    d = sq_dists(H, torch.tensor([0.0, 0.0]))
    assert d.dtype == torch.float64 and d.tolist() == [5.0, 25.0]
    q = quantise(torch.tensor([5.0, 5.0 + 1e-12, 5.0 + 1e-6, 25.0, math.inf], dtype=torch.float64))
    assert q[0] == q[1] and q[2] > q[0] and math.isinf(q[4])     # 1e-12 is noise, 1e-6 is not
