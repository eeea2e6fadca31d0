"""SSRPolicy (Alg. 1) on a fake embedder and fake demos: the planted action, caching, literal mode,
missing demo steps and the decision record."""
from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from ssr.core.geometry import flat_index, pixel_to_world
from ssr.core.types import Action, Observation
from ssr.methods.see_spot_run.policy import SSRPolicy
from ssr.records.demos import DemoStep

torch.set_num_threads(1)

PX, R = 16, 2
STAMP = np.random.default_rng(0).integers(40, 255, size=(3, 3, 3)).astype(np.uint8)  # a unique 3x3 texture


def scene(row: int, col: int) -> tuple[np.ndarray, np.ndarray]:
    """A black table with the textured 3x3 'block' centred at (row, col), 0.05 m tall."""
    color = np.zeros((PX, PX, 3), np.uint8)
    depth = np.zeros((PX, PX, 3), np.float32)
    color[row - 1:row + 2, col - 1:col + 2] = STAMP
    depth[row - 1:row + 2, col - 1:col + 2] = 0.05
    return color, depth


class PatchEmbedder:
    """ASE = the 3x3 colour and height neighbourhood of the pixel, plus a rotation feature."""

    def __init__(self, name: str = "patch", sha256: str = "a" * 64):
        self.name, self.sha256, self.calls = name, sha256, 0

    def embed(self, color, depth, primitive):
        assert color.shape == (PX, PX, 3) and color.dtype == np.uint8 and depth.dtype == np.float32
        self.calls += 1
        c = np.pad(color / 255.0, ((1, 1), (1, 1), (0, 0)))
        h = np.pad(depth[..., :1] * 10.0, ((1, 1), (1, 1), (0, 0)))
        feats = [a[i:i + PX, j:j + PX] for a in (c, h) for i in range(3) for j in range(3)]
        f = np.concatenate(feats, axis=-1)                                   # (px, px, 36)
        out = np.stack([np.concatenate([f, np.full((PX, PX, 1), 0.3 * r)], -1) for r in range(R)])
        return torch.from_numpy(out.astype(np.float32))                      # (R, px, px, 37)


class ConstEmbedder(PatchEmbedder):
    """Every action gets the same ASE: every L2 distance is 0, every re-match is action 0."""

    def embed(self, color, depth, primitive):
        self.calls += 1
        return torch.zeros(R, PX, PX, 4)


Step = DemoStep   # a demo step as the demo files hold it


class FakeDemo:
    def __init__(self, seed: int, row: int, col: int, grasp_rot: int, progresses=(1, 2, 3), task="row"):
        self.task, self.seed = task, seed
        color, depth = scene(row, col)
        self.steps = []
        for p in progresses:
            self.steps.append(Step(color, depth, Action("grasp", grasp_rot, row, col), p, p))
            self.steps.append(Step(color, depth, Action("place", 0, row, col + 2), p, p + 1))

    def step_at(self, progress, primitive):
        for s in self.steps:
            if s.progress_before == progress and s.action.primitive == primitive:
                return s
        raise ValueError(f"demo seed {self.seed} has no {primitive} step at progress {progress}")


class Masks:
    """Grasps only where something stands; places anywhere. Records its arguments."""

    def __init__(self):
        self.calls = []

    def __call__(self, height, primitive, place_dilation_m, px):
        self.calls.append((height.shape, height.dtype, primitive, place_dilation_m, px))
        return height > 0 if primitive == "grasp" else np.ones((px, px), bool)


LIVE = (8, 11)


def obs(progress=1, holding=False):
    color, depth = scene(*LIVE)
    return Observation(color=color, depth=depth, progress=progress, holding=holding)


def demos():
    return [FakeDemo(11, 4, 4, grasp_rot=1), FakeDemo(12, 10, 5, grasp_rot=0)]


def make(embedders, mode="ccd", **kw):
    kw.setdefault("mask_fn", Masks())
    return SSRPolicy(embedders, kw.pop("demos", None) or demos(), mode, 0.03, R, PX, **kw)


@pytest.mark.parametrize("mode", ["ccd", "l2cd"])
def test_chooses_the_planted_grasp_and_place(mode):
    pol = make([PatchEmbedder()], mode)
    action, d = pol.act(obs())
    # both demos match exactly (delta 0): the tie goes to demo 0, whose grasp rotation is 1
    assert action == Action("grasp", 1, *LIVE)
    assert d["chosen_pair"] == [0, 0] and d["C"][0, 0] == 0.0
    action, d = pol.act(obs(holding=True))
    assert action == Action("place", 0, LIVE[0], LIVE[1] + 2)


def test_ccd_rejects_the_uninformative_policy_and_l2cd_does_not():
    const, patch = ConstEmbedder("const", "c" * 64), PatchEmbedder()
    action, d = make([const, patch], "ccd").act(obs())
    assert d["chosen_pair"] == [1, 0] and action == Action("grasp", 1, *LIVE)
    assert (d["C"][0] > 0.02).all() and (d["C"][1] == 0).all()
    # L2CD: the constant embedder's distance is 0 too, and it comes first
    action, d = make([const, patch], "l2cd").act(obs())
    assert d["chosen_pair"] == [0, 0] and action != Action("grasp", 1, *LIVE)
    assert np.isnan(d["ccd"]).all() and d["a_rematch"] is None


def without_live_centre(masks: "Masks"):
    """A mask function: ``masks`` (recording its calls) with the live block's centre pixel forbidden."""
    def no_live_centre(height, primitive, dil, px):
        mk = masks(height, primitive, dil, px)
        mk[LIVE] = False
        return mk
    return no_live_centre


def test_masks_reach_both_frames_and_forbid_actions():
    masks = Masks()
    no_live_centre = without_live_centre(masks)

    pol = make([PatchEmbedder()], mask_fn=no_live_centre)
    action, d = pol.act(obs())
    assert (action.row, action.col) != LIVE and obs().height[action.row, action.col] > 0
    assert len(masks.calls) == 3       # live frame + 2 demo frames
    assert all(c == ((PX, PX), np.float32, "grasp", 0.03, PX) for c in masks.calls)


def test_demo_ases_are_cached_per_policy_demo_progress_primitive():
    embs = [PatchEmbedder("p0"), PatchEmbedder("p1", "b" * 64)]
    pol = make(embs)
    _, d = pol.act(obs())
    assert [e.calls for e in embs] == [3, 3] and d["demo_embeds"] == 4 and d["cache_hits"] == 0
    pol.reset({"trial": 1})
    _, d = pol.act(obs())
    assert [e.calls for e in embs] == [4, 4] and d["demo_embeds"] == 0 and d["cache_hits"] == 4
    _, d = pol.act(obs(progress=2))
    assert [e.calls for e in embs] == [7, 7] and d["demo_embeds"] == 4
    _, d = pol.act(obs(holding=True))
    assert [e.calls for e in embs] == [10, 10] and d["demo_embeds"] == 4


def test_literal_mode_recomputes_live_and_demo_ases_every_call():
    embs = [PatchEmbedder("p0"), PatchEmbedder("p1", "b" * 64)]
    pol = make(embs, literal=True)
    a1, d1 = pol.act(obs())
    a2, d2 = pol.act(obs())
    # per act: N live + N demo embeds and d2["demo_embeds"] == 4 and d2["cache_hits"] == 0
    assert [e.calls for e in embs] == [8, 8]
    assert a1 == a2 and np.array_equal(d1["C"], d2["C"])
    a3, d3 = make([PatchEmbedder("p0"), PatchEmbedder("p1", "b" * 64)]).act(obs())
    assert a3 == a1 and np.array_equal(d3["C"], d1["C"]) and np.array_equal(d3["A"], d1["A"])


def test_disk_cache_is_reused_by_a_new_policy(tmp_path):
    a1, d1 = make([PatchEmbedder()], cache_dir=tmp_path).act(obs())
    files = sorted(tmp_path.rglob("*.pt"))
    assert len(files) == 2 and all(f.parent.name == "a" * 64 for f in files)
    emb = PatchEmbedder()
    a2, d2 = make([emb], cache_dir=tmp_path).act(obs())
    assert emb.calls == 1 and d2["cache_disk_hits"] == 2 and d2["demo_embeds"] == 0
    assert a2 == a1 and np.array_equal(d2["C"], d1["C"])
    other = PatchEmbedder(sha256="f" * 64)          # different weights: never reads another's cache
    make([other], cache_dir=tmp_path).act(obs())
    assert other.calls == 3


def test_a_zeroed_or_foreign_disk_cache_entry_is_recomputed(tmp_path):
    """Issue 23 CACHE: an entry whose values were zeroed (a valid file) changed decisions under an
    unchanged fingerprint; entries now carry their sha256 and their checkpoint's."""
    a1, d1 = make([PatchEmbedder()], cache_dir=tmp_path).act(obs())
    files = sorted(tmp_path.rglob("*.pt"))
    entry = torch.load(files[0], weights_only=True)
    torch.save({**entry, "ase": torch.zeros_like(entry["ase"])}, files[0])           # zeroed values
    entry1 = torch.load(files[1], weights_only=True)
    torch.save({**entry1, "embedder_sha256": "f" * 64}, files[1])                  # another checkpoint's
    emb = PatchEmbedder()
    with pytest.warns(UserWarning) as caught:
        a2, d2 = make([emb], cache_dir=tmp_path).act(obs())
    text = " ".join(str(w.message) for w in caught)
    assert "do not match the sha256" in text and "another checkpoint" in text
    assert d2["cache_disk_hits"] == 0 and d2["demo_embeds"] == 2
    assert a2 == a1 and np.array_equal(d2["C"], d1["C"])
    a3, d3 = make([PatchEmbedder()], cache_dir=tmp_path).act(obs())                # rewritten, good again
    assert d3["cache_disk_hits"] == 2 and a3 == a1


def test_missing_demo_steps_are_skipped_or_raise():
    partial = [FakeDemo(11, 4, 4, 1), FakeDemo(12, 10, 5, 0, progresses=(1,))]
    pol = make([PatchEmbedder()], demos=partial)
    _, d = pol.act(obs(progress=2))
    assert d["demos"] == [11] and d["C"].shape == (1, 1)
    assert d["skipped_demos"][0]["seed"] == 12 and "progress 2" in d["skipped_demos"][0]["reason"]
    pol = make([PatchEmbedder()], demos=[FakeDemo(12, 10, 5, 0, progresses=(1,))])
    with pytest.raises(ValueError, match=r"task row .*grasp step at progress 2"):
        pol.act(obs(progress=2))


def test_progress_is_clipped_to_the_demo_range():
    pol = make([PatchEmbedder()], demos=[FakeDemo(11, 4, 4, 1, progresses=(3,))])
    _, d = pol.act(obs(progress=4))
    assert d["progress"] == 3 and d["progress_observed"] == 4


def test_decision_record_keys_shapes_and_json():
    embs = [ConstEmbedder("const", "c" * 64), PatchEmbedder()]
    action, d = make(embs).act(obs())
    M, N = 2, 2
    assert d["method"] == "ssr_ccd" and d["primitive"] == "grasp" and d["progress"] == 1
    assert d["policies"] == ["const", "patch"] and d["demos"] == [11, 12]
    for k in ("C", "A", "l2cd", "ccd"):
        assert d[k].shape == (M, N), k
    assert d["chosen"] == 2 and d["chosen_pair"] == [1, 0]
    assert d["A"][1, 0] == action.flat(PX)
    x, y = pixel_to_world(*LIVE, PX)
    assert d["a_l"] == {"rot": 1, "row": LIVE[0], "col": LIVE[1], "x": float(x), "y": float(y)}
    assert d["a_d"]["row"] == 4 and d["a_rematch"] == d["a_d"]
    assert set(d["timings"]) == {"embed_live_s", "embed_demo_s", "match_s"}
    assert len(d["pairs"]) == M * N
    p = d["pairs"][d["chosen"]]
    assert p["policy"] == "patch" and p["demo"] == 0 and p["a_l_px"] == list(LIVE)
    assert p["a_d_px"] == [4, 4] and p["a_rematch_px"] == [4, 4] and p["ccd"] == 0.0
    assert p["demo_color"].shape == (PX, PX, 3) and p["demo_color"].dtype == np.uint8
    assert d["A"][0, 0] == flat_index(0, 7, 10, PX)     # the constant ASE: first valid live action
    json.dumps(d, default=lambda o: o.tolist())           # serialisable once arrays become lists


def test_bad_embedder_and_demo_outputs_raise():
    class Flat(PatchEmbedder):
        def embed(self, color, depth, primitive):
            return torch.zeros(R, PX, PX)

    with pytest.raises(ValueError, match=r"\(R, px, px, D\)"):
        make([Flat()]).act(obs())
    bad = FakeDemo(11, 4, 4, 1)
    bad.steps[0].action = Action("place", 0, 4, 4)
    bad.step_at = lambda p, prim: bad.steps[0]
    with pytest.raises(ValueError, match="place step when asked for grasp"):
        make([PatchEmbedder()], demos=[bad]).act(obs())
    with pytest.raises(ValueError, match="mode"):
        make([PatchEmbedder()], mode="l1")


def test_empty_masks_fall_back_to_all_actions_with_a_note():
    nothing = lambda height, primitive, dil, px: np.zeros((px, px), bool)  # noqa: E731
    action, d = make([PatchEmbedder()], mask_fn=nothing).act(obs())
    assert action == Action("grasp", 1, *LIVE)
    assert d["notes"] == ["live mask empty: all actions allowed", "demo 0 mask empty: all actions allowed",
                          "demo 1 mask empty: all actions allowed"]
    with pytest.raises(ValueError, match="mask_fn returned"):
        make([PatchEmbedder()], mask_fn=lambda h, p, dl, px: np.ones((px, px))).act(obs())


def test_masks_false_ablation_lets_masked_actions_win_and_is_recorded():
    masks = Masks()
    no_live_centre = without_live_centre(masks)

    masked, d_on = make([PatchEmbedder()], mask_fn=no_live_centre).act(obs())
    assert (masked.row, masked.col) != LIVE
    masks.calls.clear()
    free, d_off = make([PatchEmbedder()], mask_fn=no_live_centre, masks=False).act(obs())
    assert (free.row, free.col) == LIVE and masks.calls == []      # the masks are never consulted
    assert d_on["options"]["masks"] is True and d_off["options"]["masks"] is False


class PosPatchEmbedder(PatchEmbedder):
    """PatchEmbedder plus a channel 0.01 * col: exact texture matches keep CCD 0, but the L2CD of
    a demo grows with its column distance from the live block."""

    def embed(self, color, depth, primitive):
        base = super().embed(color, depth, primitive)
        cols = torch.arange(PX, dtype=torch.float32).view(1, 1, PX, 1).expand(R, PX, PX, 1) * 0.01
        return torch.cat([base, cols], -1)


def test_tie_break_l2cd_breaks_exact_ccd_ties_by_l2cd():
    first, d_first = make([PosPatchEmbedder()], "ccd").act(obs())
    assert (d_first["C"] == 0).all() and d_first["n_tied"] == 2        # both demos cycle back exactly
    l2 = d_first["l2cd"][0]
    assert l2[0] == pytest.approx(0.07, abs=1e-6) and l2[1] == pytest.approx(0.06, abs=1e-6)
    assert d_first["chosen_pair"] == [0, 0] and first == Action("grasp", 1, *LIVE)   # demo 0's rotation
    by_l2, d_l2 = make([PosPatchEmbedder()], "ccd", tie_break="l2cd").act(obs())
    assert d_l2["chosen_pair"] == [0, 1] and by_l2 == Action("grasp", 0, *LIVE)     # demo 1: smaller L2CD
    assert d_first["options"]["tie_break"] == "first" and d_l2["options"]["tie_break"] == "l2cd"
    with pytest.raises(ValueError, match="tie_break"):
        make([PosPatchEmbedder()], tie_break="random")


def test_n_tied_is_one_without_ties():
    const = ConstEmbedder("const", "c" * 64)
    _, d = make([const, PosPatchEmbedder()], "ccd").act(obs())
    assert d["n_tied"] == 2 and d["chosen_pair"][0] == 1
    _, d = make([const], "ccd").act(obs())
    assert d["n_tied"] >= 1
