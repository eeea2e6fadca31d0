"""The classic TransporterNet port bugs, tested with hand-made feature nets on scenes drawn in world
coordinates (independent of the warp code): rotation sign, crop/correlation alignment, flatten order,
and augmentation labels that agree with what the networks see."""
from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from torch import nn

from ssr.core.geometry import pixel_to_world, resolution, unflat_index, world_to_pixel
from ssr.core.types import Action
from ssr.methods.transporter.attention import Attention
from ssr.methods.transporter.augment import rotate_about_centre, sample_se2, se2_point, se2_warp_image, warp
from ssr.methods.transporter.network import FILL, TransporterModel, preprocess
from ssr.methods.transporter.train import Sample, make_item
from ssr.methods.transporter.transport import Transport

torch.set_num_threads(1)
PX = 32
RED, BLUE = (255, 0, 0), (0, 0, 255)
# An L with unequal arms (no rotational symmetry), in object-frame pixels (x along the object's yaw, y):
L = [(0, 0), (1, 0), (2, 0), (3, 0), (0, 1), (0, 2)]
# The same L at twice the size (2 px wide arms), robust to nearest sampling at any angle.
L2 = sorted({(2 * u + a, 2 * v + b) for u, v in L for a in (0, 1) for b in (0, 1)})


def draw(objects, px=PX):
    """objects: [(cells, (row, col), yaw_deg, rgb, height_m)] -> color (px,px,3) uint8, height (px,px) float32.
    A pixel belongs to cell (u, v) when its centre, in the object's frame (world yaw about +z), rounds to it."""
    rows, cols = np.meshgrid(np.arange(px), np.arange(px), indexing="ij")
    x, y = pixel_to_world(rows, cols, px)
    color, height = np.zeros((px, px, 3), np.uint8), np.zeros((px, px), np.float32)
    for cells, (r0, c0), yaw, rgb, h in objects:
        cx, cy = pixel_to_world(r0, c0, px)
        a = math.radians(yaw)
        u = np.round((math.cos(a) * (x - cx) + math.sin(a) * (y - cy)) / resolution(px)).astype(int)
        v = np.round((-math.sin(a) * (x - cx) + math.cos(a) * (y - cy)) / resolution(px)).astype(int)
        m = np.zeros((px, px), bool)
        for cu, cv in cells:
            m |= (u == cu) & (v == cv)
        color[m], height[m] = rgb, h
    return color, height


def turn_pixel(rc, deg, px=PX):
    """Pixel centre turned by +deg about the world origin (the workspace centre)."""
    x, y = pixel_to_world(*rc, px)
    a = math.radians(deg)
    r, c = world_to_pixel(math.cos(a) * x - math.sin(a) * y, math.sin(a) * x + math.cos(a) * y, px)
    return int(r), int(c)


def channel_feature(ch: int) -> nn.Conv2d:
    """(K, 6, H, W) -> (K, 1, H, W): channel ch minus its empty-pixel value (0 on empty space and padding)."""
    conv = nn.Conv2d(6, 1, 1)
    with torch.no_grad():
        conv.weight.zero_()
        conv.weight[0, ch] = 1.0
        conv.bias.fill_(-float(FILL[ch]))
    return conv


def matched_filter(cells, ch: int) -> nn.Sequential:
    """Scores, per pixel, how well the shape at yaw 0 anchored at that pixel matches channel ch."""
    m = max(max(abs(u), abs(v)) for u, v in cells)
    conv = nn.Conv2d(1, 1, 2 * m + 1, padding=m, bias=False)
    with torch.no_grad():
        conv.weight.zero_()
        for u, v in cells:
            conv.weight[0, 0, m + v, m + u] = 1.0  # row offset = y = v, col offset = x = u
    return nn.Sequential(channel_feature(ch), conv)


def argmax3(logits: torch.Tensor) -> tuple[int, int, int]:
    """(bins, H, W) -> (bin, row, col) of the maximum, via the package's flatten order."""
    return unflat_index(int(torch.argmax(logits.reshape(-1))), logits.shape[-1])


def test_warp_turns_content_like_world_yaw():
    _, h0 = draw([(L, (10, 12), 0, RED, 0.05)])
    _, h90 = draw([(L, (10, 12), 90, RED, 0.05)])
    _, hm90 = draw([(L, (10, 12), -90, RED, 0.05)])
    assert not np.array_equal(h90, hm90)  # the L tells +90 from -90
    t = torch.from_numpy(h0)[None, None]
    got = warp(t, math.pi / 2, (10, 12), (PX, PX), (10, 12))[0, 0].numpy()
    np.testing.assert_array_equal(got, h90)
    # whole image about its centre == the scene turned about the world origin
    _, h_turn = draw([(L, turn_pixel((10, 12), 90), 90, RED, 0.05)])
    np.testing.assert_array_equal(rotate_about_centre(t, math.pi / 2)[0, 0].numpy(), h_turn)
    # the augmentation warp (turn + shift) moves the content where se2_point says
    r, c = (round(v) for v in se2_point((10, 12), math.pi / 2, (3.0, -2.0), PX))
    _, h_aug = draw([(L, (r, c), 90, RED, 0.05)])
    np.testing.assert_array_equal(se2_warp_image(h0[..., None], math.pi / 2, (3.0, -2.0))[..., 0], h_aug)


@pytest.mark.parametrize("yaw_bin", [0, 1, 2, 3])
def test_attention_bin_follows_scene_rotation(yaw_bin):
    att = Attention(matched_filter(L, 3), n_bins=4, span=2 * math.pi, fill=FILL)
    color, height = draw([(L, (9, 21), 90 * yaw_bin, RED, 0.05)])
    assert argmax3(att(preprocess(color, height))) == (yaw_bin, 9, 21)
    # the whole scene turned by +90 deg: the bin moves by +1 (not -1) and the pixel turns with it
    color, height = draw([(L, turn_pixel((9, 21), 90), 90 * yaw_bin + 90, RED, 0.05)])
    assert argmax3(att(preprocess(color, height))) == ((yaw_bin + 1) % 4, *turn_pixel((9, 21), 90))


def test_attention_half_span_for_parallel_jaw():
    att = Attention(matched_filter(L, 3), n_bins=2, span=math.pi, fill=FILL)
    for yaw_bin in (0, 1):
        assert argmax3(att(preprocess(*draw([(L, (20, 6), 90 * yaw_bin, RED, 0.05)])))) == (yaw_bin, 20, 6)


@pytest.mark.parametrize("n_rot,shape,crop", [(4, L, 8), (8, L2, 16)])
def test_transport_bin_follows_target_rotation(n_rot, shape, crop):
    """Crop the object at p in scene A; the same shape sits at q turned by +theta in scene B.
    The correlation must peak at (bin theta, q): the crop is turned by +psi_j, like the world yaw."""
    tr = Transport(channel_feature(3), channel_feature(3), n_rot=n_rot, crop_px=crop, fill=FILL)
    p, q = (12, 14), (8, 20)
    kern = tr.kernels(preprocess(*draw([(shape, p, 0, RED, 0.05)])), p)
    for j in range(n_rot):
        key = tr.keys(preprocess(*draw([(shape, q, j * 360 / n_rot, RED, 0.05)])))
        assert argmax3(tr.correlate(key, kern)) == (j, *q), f"target turned by bin {j}"


@pytest.mark.parametrize("p", [(16, 16), (15, 17), (0, 0), (0, 31), (31, 0), (31, 31), (1, 30)])
def test_crop_correlation_alignment_is_exact(p):
    """A kernel cut at pixel p of a feature map scores highest at p, at the centre and at the border.
    Zero-mean random features with zero padding, so only the features themselves can match."""
    g = torch.Generator().manual_seed(7)
    x = torch.randn(1, 6, PX, PX, generator=g)
    tr = Transport(nn.Identity(), nn.Identity(), n_rot=4, crop_px=8, fill=0.0)
    logits = tr(x, p)
    assert logits.shape == (4, PX, PX)
    assert argmax3(logits) == (0, *p)


@pytest.mark.parametrize("a,b", [((5, 7), (20, 22)), ((16, 16), (29, 0)), ((29, 28), (0, 2))])
def test_translated_object_found_at_new_pixel(a, b):
    tr = Transport(channel_feature(3), channel_feature(3), n_rot=4, crop_px=8, fill=FILL)
    kern = tr.kernels(preprocess(*draw([(L, a, 0, RED, 0.05)])), a)
    key = tr.keys(preprocess(*draw([(L, b, 0, RED, 0.05)])))
    assert argmax3(tr.correlate(key, kern)) == (0, *b)


def handmade_model(symmetric: bool, n_world_rot: int = 4) -> TransporterModel:
    """Pick: matches the red L at yaw 0 (colour channel 0); place: height features."""
    return TransporterModel(PX, n_world_rot, 4, 4, 8, grasp_symmetric=symmetric, pick_fcn=matched_filter(L, 0),
                            key_net=channel_feature(3), query_net=channel_feature(3))


def scene(pick_rc, pick_yaw, place_rc, place_yaw):
    """A red L (5 cm) to pick and a taller blue L (15 cm) marking where and how it goes."""
    return draw([(L, pick_rc, pick_yaw, RED, 0.05), (L, place_rc, place_yaw, BLUE, 0.15)])


def test_flatten_order_labels_match_logits():
    model = handmade_model(symmetric=False)
    x = preprocess(*scene((6, 20), 90, (24, 9), 180))
    lp, lq = model.attention(x), model.transport(x, (6, 20))
    assert int(torch.argmax(lp.reshape(-1))) == model.pick_label(1, 6, 20)
    assert int(torch.argmax(lq.reshape(-1))) == model.place_label(1, 2, 24, 9)
    good = model.loss(x, model.pick_label(1, 6, 20), (6, 20), model.place_label(1, 2, 24, 9))
    swapped = model.loss(x, model.pick_label(1, 20, 6), (6, 20), model.place_label(1, 2, 9, 24))
    assert good[0] < swapped[0] and good[1] < swapped[1]
    pred = model.predict(x)
    assert (pred["pick"]["rot"], pred["pick"]["row"], pred["pick"]["col"]) == (1, 6, 20)
    assert (pred["place"]["rot"], pred["place"]["row"], pred["place"]["col"]) == (2, 24, 9)


def test_readout_maps_bins_to_the_world_grid():
    m = handmade_model(symmetric=True, n_world_rot=8)  # pick/place bins of 90 deg, world grid of 45 deg
    assert [m.pick_world_rot(b) for b in range(2)] == [0, 2]
    assert m.place_world_rot(2, 1) == 4 and m.place_world_rot(6, 3) == 4
    # world yaw 90 and 270 deg are the same parallel-jaw grasp (bin 1); 180 deg is bin 0
    assert m.pick_label(2, 3, 4) == m.pick_label(6, 3, 4) == (1 * PX + 3) * PX + 4
    assert m.pick_label(4, 3, 4) == m.pick_label(0, 3, 4) == 3 * PX + 4
    assert m.place_label(2, 4, 5, 6) == (1 * PX + 5) * PX + 6


@pytest.mark.parametrize("turn", [0, 90])
def test_model_readout_follows_scene_rotation(turn):
    """End to end (parallel-jaw pick over 180 deg): turning the scene by +90 deg moves the grasp and the
    place rotation by +90 deg (one world bin of 4) and moves both pixels with the scene."""
    model = handmade_model(symmetric=True)
    P, Q = (7, 9), (22, 24)
    x = preprocess(*scene(turn_pixel(P, turn), turn, turn_pixel(Q, turn), 90 + turn))
    pred = model.predict(x)
    k = turn // 90
    assert (pred["pick"]["rot"], pred["pick"]["row"], pred["pick"]["col"]) == (k, *turn_pixel(P, turn))
    assert (pred["place"]["rot"], pred["place"]["row"], pred["place"]["col"]) == (1 + k, *turn_pixel(Q, turn))


def test_augmentation_labels_agree_with_what_the_nets_see():
    """After a random SE(2) augmentation, the hand-made nets' argmax equals the labels: the grasp yaw
    label turns with the content, the relative place label does not change."""
    model = TransporterModel(PX, 4, 4, 4, 16, grasp_symmetric=False, pick_fcn=matched_filter(L2, 0),
                             key_net=channel_feature(3), query_net=channel_feature(3))
    P, Q = (10, 10), (21, 21)
    color, height = draw([(L2, P, 90, RED, 0.05), (L2, Q, 180, BLUE, 0.15)])
    s = Sample(color, height, Action("grasp", 1, *P), Action("place", 2, *Q), 0, 0)
    rng, checked = np.random.default_rng(3), 0
    while checked < 6:
        item = make_item(model, s, rng, 60.0)
        deg = math.degrees(item.theta) % 90
        if abs(deg - 45) < 25:  # the nearest 90-deg bin is ambiguous near 45 deg
            continue
        checked += 1
        bp, rp, cp = unflat_index(item.pick_flat, PX)
        gb, gr, gc = argmax3(model.attention(item.x))
        assert gb == bp and abs(gr - rp) <= 1 and abs(gc - cp) <= 1, (
            math.degrees(item.theta), (gb, gr, gc), (bp, rp, cp))
        bq, rq, cq = unflat_index(item.place_flat, PX)
        assert bq == 1
        hb, hr, hc = argmax3(model.transport(item.x, item.pick_rc))
        assert hb == bq and abs(hr - rq) <= 1 and abs(hc - cq) <= 1, (
            math.degrees(item.theta), (hb, hr, hc), (bq, rq, cq))


def test_augmentation_keeps_points_inside():
    rng = np.random.default_rng(0)
    for _ in range(200):
        pts = [(0, 0), (31, 30)]
        theta, t, moved = sample_se2(rng, PX, pts, 60.0)
        assert all(0 <= r < PX and 0 <= c < PX for r, c in moved)
        assert moved == [tuple(round(v) for v in se2_point(p, theta, t, PX)) for p in pts]
