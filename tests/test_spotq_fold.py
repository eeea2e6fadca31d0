"""Inference with each BatchNorm folded into its conv (ssr.methods.spotq.trunks.SmallTrunk): the same
function as conv -> BN -> ReLU to float rounding, refolded after every optimiser step."""
from __future__ import annotations

import numpy as np
import torch

from ssr.core.config import load_profile
from ssr.methods.spotq.network import QNetwork


def _unfolded_q(net: QNetwork, color, depth, primitive: str) -> torch.Tensor:
    """Eval-mode Q maps through the plain conv -> BN -> ReLU modules (grad enabled: no folding)."""
    net.eval()
    with torch.enable_grad():
        sub = net._net(primitive)
        c, d = net.prepare(color, depth)
        rots = list(range(net.n_rotations))
        ase = net._ase_rotated_back(sub, c.expand(len(rots), -1, -1, -1), d.expand(len(rots), -1, -1, -1),
                                    net._angles(rots))
        return net._to_pixels(sub.final(ase))[:, 0].detach()


def _scene(px: int):
    rng = np.random.default_rng(0)
    return rng.integers(0, 256, (px, px, 3), dtype=np.uint8), (rng.random((px, px, 3)) * 0.1).astype(np.float32)


def _trained_net() -> QNetwork:
    prof = load_profile("smoke")
    torch.manual_seed(0)
    net = QNetwork(prof.world, prof.spotq).to(memory_format=torch.channels_last)
    color, depth = _scene(net.px)
    opt = torch.optim.Adam(net.parameters(), lr=1e-2)
    for _ in range(3):   # non-trivial BN statistics and weights
        net.train()
        out = net.forward_rotation(color[None], depth[None], "grasp", [1])
        loss = out.square().mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    return net


def test_folded_inference_matches_conv_bn_relu():
    net = _trained_net()
    color, depth = _scene(net.px)
    for primitive in ("grasp", "place"):
        ref = _unfolded_q(net, color, depth, primitive)
        q = net.q_maps(color, depth, primitive)
        assert torch.allclose(q, ref, rtol=1e-5, atol=1e-5 * float(ref.abs().max()))


def test_folded_weights_follow_every_optimiser_step():
    net = _trained_net()
    color, depth = _scene(net.px)
    before = net.q_maps(color, depth, "grasp")
    opt = torch.optim.SGD(net.parameters(), lr=0.5)
    net.train()
    loss = net.forward_rotation(color[None], depth[None], "grasp", [0]).square().mean()
    opt.zero_grad()
    loss.backward()
    opt.step()
    after = net.q_maps(color, depth, "grasp")
    assert not torch.equal(before, after)           # the fold was rebuilt, not reused stale
    ref = _unfolded_q(net, color, depth, "grasp")
    assert torch.allclose(after, ref, rtol=1e-5, atol=1e-5 * float(ref.abs().max()))


def test_loading_a_state_dict_refolds():
    a, b = _trained_net(), QNetwork(load_profile("smoke").world, load_profile("smoke").spotq)
    color, depth = _scene(a.px)
    b.q_maps(color, depth, "grasp")                 # folds b's own initial weights
    b.load_state_dict(a.state_dict())
    ref = _unfolded_q(a, color, depth, "grasp")
    assert torch.allclose(b.q_maps(color, depth, "grasp"), ref, rtol=1e-5, atol=1e-5 * float(ref.abs().max()))
