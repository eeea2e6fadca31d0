"""SPOT-Q network: Q = ASE . w, rotation sign convention, world-rotation consistency, DenseNet."""
import math

import numpy as np
import pytest
import torch

from ssr.core.config import load_profile
from ssr.core.geometry import rotation_angle
from ssr.methods.spotq.network import ASE_DIM, QNetwork, rotate
from ssr.methods.spotq.trunks import DenseNet121Trunk, densenet_feature_keys

torch.set_num_threads(1)


def make_net(n_rotations=4, px=32, seed=0):
    torch.manual_seed(seed)
    prof = load_profile("smoke", {"world": {"n_rotations": n_rotations, "heightmap_px": px}})
    net = QNetwork(prof.world, prof.spotq)
    # Non-trivial BN running statistics so eval mode is not an identity.
    for m in net.modules():
        if isinstance(m, torch.nn.BatchNorm2d):
            m.running_mean.uniform_(-0.2, 0.2)
            m.running_var.uniform_(0.5, 1.5)
    return net


def scene(px=32, seed=1):
    """A table with two coloured blocks of different heights, plus a little sensor noise."""
    rng = np.random.default_rng(seed)
    color = np.full((px, px, 3), 90, np.uint8)
    depth = np.zeros((px, px, 3), np.float32)
    for (r0, c0, h, rgb) in ((5, 18, 0.05, (255, 87, 89)), (20, 6, 0.1, (78, 121, 167))):
        r0, c0 = r0 + int(rng.integers(0, 3)), c0 + int(rng.integers(0, 3))
        color[r0:r0 + 7, c0:c0 + 6] = rgb
        depth[r0:r0 + 7, c0:c0 + 6] = h
    color = np.clip(color + rng.integers(-5, 6, color.shape), 0, 255).astype(np.uint8)
    depth += rng.random((px, px, 3), dtype=np.float32) * 0.002
    return color, depth


@pytest.mark.parametrize("primitive", ["grasp", "place"])
def test_q_equals_ase_dot_final_weight(primitive):
    net = make_net()
    c, d = scene()
    q = net.q_maps(c, d, primitive)
    e = net.embed(c, d, primitive)
    w = net.final_weight(primitive)
    assert q.shape == (4, 32, 32) and e.shape == (4, 32, 32, ASE_DIM) and w.shape == (ASE_DIM,)
    assert q.abs().max() > 1e-3  # not a degenerate all-zero map
    torch.testing.assert_close(e @ w, q, atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(net.q_maps(c, d, primitive, rotations=[2]), q[2:3])


def test_rotation_sign_matches_world_yaw():
    """Rotating the input of rotation r brings a bar at world yaw theta_r onto +x (the cols)."""
    px, R = 33, 8
    c0 = (px - 1) / 2
    for r in range(R):
        th = rotation_angle(r, R)
        img = torch.zeros(1, 1, px, px)
        for t in np.linspace(2, 14, 25):  # world direction (cos th, sin th) = (+col, +row)
            img[0, 0, int(round(c0 + t * math.sin(th))), int(round(c0 + t * math.cos(th)))] = 1
        out = rotate(img, torch.tensor([-th]))[0, 0]
        rows, cols = torch.nonzero(out > 0.5, as_tuple=True)
        assert len(rows) > 5
        assert (rows.float() - c0).abs().max() <= 1.0, f"rotation {r}: bar not on the centre row"
        assert (cols.float() - c0).min() >= 0.0, f"rotation {r}: bar on -x, wrong rotation sign"


@pytest.mark.parametrize("n_rotations", [4, 8])
def test_world_rotation_consistency(n_rotations):
    """Scene rotated +90 deg in the world (CCW from +x to +y) -> Q of rotation r + R/4 is Q of
    rotation r rotated by +90 deg. In array terms: I2[i, j] = I[px-1-j, i] = np.rot90(I, -1).

    Exact where theta_r is a multiple of 90 deg. At 45 deg, nearest-neighbour rotation of an
    even-sided grid has exact ties along the diagonals (a sample point falls midway between two
    pixels), which no rounding rule resolves symmetrically, so those maps agree only closely."""
    net = make_net(n_rotations)
    c, d = scene()
    k = n_rotations // 4
    c2 = np.ascontiguousarray(np.rot90(c, -1, axes=(0, 1)))
    d2 = np.ascontiguousarray(np.rot90(d, -1, axes=(0, 1)))
    for primitive in ("grasp", "place"):
        q = net.q_maps(c, d, primitive).numpy()
        q2 = net.q_maps(c2, d2, primitive).numpy()
        for r in range(n_rotations):
            expected = np.rot90(q[r], -1)
            got = q2[(r + k) % n_rotations]
            if (4 * r) % n_rotations == 0:
                np.testing.assert_allclose(got, expected, atol=1e-5, rtol=1e-4)
            else:
                assert np.corrcoef(got.ravel(), expected.ravel())[0, 1] > 0.85
                # the wrong direction (-90 deg) would match far worse
                assert np.abs(got - expected).mean() < 0.3 * np.abs(got - np.rot90(q[r], 1)).mean()
    # and the map really depends on the rotation (otherwise the test above is vacuous)
    q = net.q_maps(c, d, "grasp").numpy()
    assert np.abs(q[0] - q[1]).max() > 1e-3
    assert np.abs(q[1] - np.rot90(q[0], -1)).max() > 1e-3


def test_forward_rotation_matches_q_maps_and_keeps_grads():
    net = make_net()
    c, d = scene()
    c2, d2 = scene(seed=2)
    net.eval()
    out = net.forward_rotation(np.stack([c, c2]), np.stack([d, d2]), "place", [3, 1])
    assert out.shape == (2, 32, 32) and out.requires_grad
    torch.testing.assert_close(out[0].detach(), net.q_maps(c, d, "place")[3], atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(out[1].detach(), net.q_maps(c2, d2, "place")[1], atol=1e-5, rtol=1e-5)
    net.train()
    net.zero_grad()
    net.forward_rotation(c, d, "place", [0])[0, 5, 5].backward()
    assert all(p.grad is None for p in net.nets["grasp"].parameters())
    assert net.nets["place"].final.weight.grad.abs().sum() > 0
    assert net.training  # q_maps restores the module's mode
    net.q_maps(c, d, "grasp")
    assert net.training


def test_input_errors():
    net = make_net()
    c, d = scene()
    with pytest.raises(ValueError, match="uint8"):
        net.q_maps(c.astype(np.float32), d, "grasp")
    with pytest.raises(ValueError, match="primitive"):
        net.q_maps(c, d, "push")
    with pytest.raises(ValueError, match="rotation"):
        net.forward_rotation(c, d, "grasp", [4])
    with pytest.raises(ValueError, match=r"\(B, 32, 32, 3\)"):
        net.q_maps(c[:16], d[:16], "grasp")


def test_densenet121_structure_and_weight_loading(tmp_path):
    torch.manual_seed(0)
    trunk = DenseNet121Trunk()
    n = sum(p.numel() for p in trunk.parameters())
    assert n == 6_953_856  # torchvision densenet121 (7,978,856) minus its 1000-way classifier
    assert trunk.out_channels == 1024 and trunk.stride == 32
    trunk.eval()
    x = torch.randn(1, 3, 64, 64)
    with torch.no_grad():
        y = trunk(x)
    assert y.shape == (1, 1024, 2, 2)
    # A torchvision-style file: "features." prefix, a classifier, and legacy "norm.1" names.
    state = {"features." + k: v for k, v in trunk.features.state_dict().items()}
    state = {k.replace("denselayer3.norm1.", "denselayer3.norm.1."): v for k, v in state.items()}
    state["classifier.weight"] = torch.zeros(1000, 1024)
    path = tmp_path / "densenet121.pth"
    torch.save(state, path)
    assert "denseblock2.denselayer3.norm1.weight" in densenet_feature_keys(state)
    torch.manual_seed(1)
    other = DenseNet121Trunk(str(path)).eval()
    with torch.no_grad():
        torch.testing.assert_close(other(x), y)
    del state["features.norm5.weight"]
    torch.save(state, path)
    with pytest.raises(RuntimeError, match="norm5.weight"):
        DenseNet121Trunk(str(path))
    with pytest.raises(FileNotFoundError, match="never downloaded"):
        DenseNet121Trunk(str(tmp_path / "missing.pth"))


@pytest.mark.parametrize("px,zoom,stride", [(64, 1, 4), (96, 1, 4), (48, 1, 4), (16, 1, 4), (224, 2, 32), (32, 2, 32)])
def test_upsampling_only_the_cropped_cells_is_bit_identical(px, zoom, stride):
    """QNetwork._to_pixels upsamples just the low-resolution rows its centre crop reads."""
    import types

    import torch.nn.functional as F

    from ssr.methods.spotq.network import low_res_crop, padded_side

    side = padded_side(px, zoom, stride)
    low, up, crop = side // stride, stride // zoom, (side // zoom - px) // 2
    if (side // zoom - px) % 2:
        pytest.skip("not a shape QNetwork accepts (asymmetric padding)")
    x = torch.randn(3, 5, low, low, generator=torch.Generator().manual_seed(px))
    want = F.interpolate(x, scale_factor=up, mode="bilinear", align_corners=False)[:, :, crop:crop + px, crop:crop + px]
    net = types.SimpleNamespace(_low_rows=low_res_crop(crop, px, up, low), upsample=up, px=px, crop=crop)
    got = QNetwork._to_pixels(net, x)
    assert got.shape == want.shape and torch.equal(got, want)
    lo, hi, _ = net._low_rows
    if px in (64, 96, 224):                             # the cpu grid and the grid study's: fewer rows upsampled
        assert hi - lo < low


def _source_coords(angle: float, side: int) -> tuple[np.ndarray, np.ndarray]:
    """Float64 source (col, row) pixel coordinates of a content rotation by ``angle``."""
    n = (2 * np.arange(side) + 1) / side - 1
    yn, xn = np.meshgrid(n, n, indexing="ij")
    c, s = math.cos(-angle), math.sin(-angle)
    return ((c * xn - s * yn + 1) * side - 1) / 2, ((s * xn + c * yn + 1) * side - 1) / 2


@pytest.mark.parametrize("side", [46, 92])
def test_rotation_is_grid_sample_except_at_half_pixel_ties(side):
    """``rotate`` reads the pixel float32 ``grid_sample`` reads, except where the source point
    lies within float32 rounding of a half-pixel boundary (where kernels disagree)."""
    from ssr.methods.spotq.network import rotation_theta
    torch.manual_seed(0)
    x = torch.rand(1, 1, side, side)
    for r in range(16):
        th = rotation_angle(r, 16)
        a = torch.tensor([-th], dtype=torch.float32)
        grid = torch.nn.functional.affine_grid(rotation_theta(-a), [1, 1, side, side], align_corners=False)
        ref = torch.nn.functional.grid_sample(x, grid, mode="nearest", align_corners=False)[0, 0]
        out = rotate(x, a)[0, 0]
        differ = (out != ref).numpy()
        sx, sy = _source_coords(float(a), side)
        near_tie = (np.abs(np.abs(sx - np.floor(sx)) - 0.5) < 1e-4) | (np.abs(np.abs(sy - np.floor(sy)) - 0.5) < 1e-4)
        assert not (differ & ~near_tie).any(), f"rotation {r}: differs away from a half-pixel tie"
        assert differ.sum() <= 2 * side   # the ties lie on the centre row / column or a diagonal


@pytest.mark.slow
def test_rotation_does_not_depend_on_the_cpu_kernel():
    """The same rotated images under torch's plain (non-vectorised) kernels as under this
    machine's (float32 ``grid_sample`` differs at 315 deg on 2 of 92 x 92 pixels on AVX2)."""
    import os
    import subprocess
    import sys
    code = ("import hashlib, torch; from ssr.core.geometry import rotation_angle; "
            "from ssr.methods.spotq.network import rotate\n"
            "x = torch.arange(92 * 92, dtype=torch.float32).reshape(1, 1, 92, 92).expand(16, 1, 92, 92)\n"
            "a = torch.tensor([-rotation_angle(r, 16) for r in range(16)], dtype=torch.float32)\n"
            "print(hashlib.sha256(rotate(x, a).numpy().tobytes()).hexdigest())")
    runs = {level: subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                                  env=dict(os.environ, **({"ATEN_CPU_CAPABILITY": level} if level else {})))
            for level in ("default", None)}
    assert runs["default"].stdout.strip() == runs[None].stdout.strip()
