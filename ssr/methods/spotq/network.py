"""Good Robot's fully convolutional SPOT-Q network with rotate / rotate-back (``docs/original_protocol.md`` §5).

One sub-network per primitive ("grasp", "place"). Each has a colour trunk and a depth trunk
(``ssr.methods.spotq.trunks``) whose features are concatenated, then the original head:
BN -> ReLU -> 1x1 conv to 64 (no bias) -> BN -> ReLU  = the 64-d Action-State Embedding (ASE),
then the final 1x1 conv 64 -> 1 (no bias) = Q.

Pipeline for rotation r of R, theta_r = 2 pi r / R (``geometry.rotation_angle``):
1. colour (px, px, 3) uint8 -> /255 -> ImageNet mean/std; depth (px, px, 3) metres ->
   (d - 0.01) / 0.03. The raw images are zoomed (nearest, ``trunks.INPUT_ZOOM``: 1 for
   "small", 2 for "densenet121" as in the original) and zero-padded to side S, the smallest
   multiple of the trunk stride >= zoom * px * sqrt(2), before normalisation (so padding becomes
   the normalised value of a black, zero-height pixel, as in the original).
2. The padded input is rotated by -theta_r (nearest, ``rotate``), so that an object at
   world yaw theta_r appears at yaw 0: the network always judges a gripper at yaw 0.
3. Trunks + head up to the ASE, at side S / stride.
4. The ASE is rotated back by +theta_r (nearest), upsampled bilinearly by stride / zoom and the
   centre px x px crop kept: one ASE per heightmap pixel.
5. Q = final conv of the ASE. Rotation, nearest resampling and bilinear upsampling act on each
   channel linearly and the final 1x1 conv acts on channels only, so applying the final conv
   before or after steps 4 is the same function; ``q_maps`` applies it at low resolution
   (cheaper) and ``Q == embed @ final_weight`` holds to float tolerance.

Sign convention (``ssr.core.geometry``): heightmap row = world y, col = world x, both
increasing, and yaw is counter-clockwise in the world x-y plane, i.e. from +col towards +row.
``affine_grid``'s normalised (x, y) are (col, row) with the same orientation, so a rotation
matrix in world (x, y) is used unchanged: rotating the *content* by -theta samples the input
at R(+theta) q for each output point q. For a square image this is an exact rotation.
With ``primitives.action_pose`` (at yaw 0 the jaws close along world x), the network therefore
always judges jaws closing along its input's +col axis.
Consequence (tested): if the scene is rotated by +phi = 2 pi k / R in the world, the Q map of
rotation (r + k) mod R is the Q map of rotation r rotated by +phi.
"""
from __future__ import annotations

import functools
import math
from dataclasses import asdict
from typing import Iterable, Sequence

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from ssr.core.config import SpotQCfg, WorldCfg
from ssr.core.geometry import PRIMITIVES, rotation_angle
from ssr.methods.spotq.trunks import INPUT_ZOOM, build_trunk, init_weights

ASE_DIM = 64
COLOR_MEAN = (0.485, 0.456, 0.406)
COLOR_STD = (0.229, 0.224, 0.225)
DEPTH_MEAN_M, DEPTH_STD_M = 0.01, 0.03
# Rotations per batch in the no-grad forward: all at once for the small trunk; DenseNet at
# 640 px holds large concatenated activations, so it goes a few at a time on a GPU and one at
# a time on a CPU (measured: 1.25 s per rotation singly vs 1.35 s in pairs, 1 thread).
INFER_CHUNK = {"small": 64, "densenet121": 4}
INFER_CHUNK_CPU = {"small": 64, "densenet121": 1}


def padded_side(px: int, zoom: int, stride: int) -> int:
    """Smallest multiple of ``stride`` >= zoom * px * sqrt(2): room to rotate the zoomed map."""
    return int(math.ceil(zoom * px * math.sqrt(2) / stride) * stride)


def rotation_theta(angles: torch.Tensor) -> torch.Tensor:
    """(B,) radians -> (B, 2, 3) affine_grid matrices that rotate image content by -angle
    (the reference that ``rotate`` follows in float64; tests compare the two).

    ``grid_sample`` reads output point q from input point theta @ q; theta = R(+angle) thus
    moves content by R(-angle). Pass -angle to rotate content by +angle."""
    c, s = torch.cos(angles), torch.sin(angles)
    z = torch.zeros_like(c)
    return torch.stack([torch.stack([c, -s, z], -1), torch.stack([s, c, z], -1)], 1)


@functools.lru_cache(maxsize=256)
def _rotation_index(angles: tuple[float, ...], side: int, device: str) -> tuple[torch.Tensor, torch.Tensor]:
    """(B, side * side) int64 flat source pixels and (B, 1, side * side) bool "inside" of a
    nearest-neighbour rotation of square images' content by ``angles`` (radians).

    Each output pixel reads the source pixel that ``grid_sample(mode="nearest",
    align_corners=False)`` would read through ``affine_grid(rotation_theta(-angle))``, but the
    coordinates are computed here in float64 from the C library's scalar cos / sin and IEEE
    multiply / add, then rounded half to even once. ``grid_sample`` computes them in float32,
    and its vectorised and scalar kernels round differently: a coordinate next to a half-pixel
    boundary then flips to the neighbouring pixel, so two CPUs fed the same network different
    inputs (measured: 2 of 8464 pixels at 315 deg, enough to change a trial). These indices are
    the same on every machine. Built once per rotation set and side."""
    cos_sin = [(math.cos(-a), math.sin(-a)) for a in angles]             # scalar libm, not SIMD
    c = torch.tensor([cs[0] for cs in cos_sin], dtype=torch.float64)[:, None, None]
    s = torch.tensor([cs[1] for cs in cos_sin], dtype=torch.float64)[:, None, None]
    n = (2 * torch.arange(side, dtype=torch.float64) + 1) / side - 1      # pixel centres in [-1, 1]
    yn, xn = torch.meshgrid(n, n, indexing="ij")                          # rows = y, cols = x
    gx, gy = c * xn - s * yn, s * xn + c * yn                             # (B, side, side) source
    ix = torch.round(((gx + 1) * side - 1) / 2)
    iy = torch.round(((gy + 1) * side - 1) / 2)
    inside = (ix >= 0) & (ix <= side - 1) & (iy >= 0) & (iy <= side - 1)
    flat = (iy.clamp(0, side - 1) * side + ix.clamp(0, side - 1)).to(torch.int64)
    return flat.reshape(len(angles), -1).to(device), inside.reshape(len(angles), 1, -1).to(device)


def rotate(x: torch.Tensor, content_angle: torch.Tensor) -> torch.Tensor:
    """Rotate (B, C, H, W) square images' content by ``content_angle`` (B,) radians
    counter-clockwise in the (col, row) = world (x, y) frame, about the image centre, with
    nearest-neighbour sampling and zeros outside (:func:`_rotation_index`; differentiable in x)."""
    B, C, H, W = x.shape
    if H != W:
        raise ValueError(f"rotate takes square images, got {H} x {W}")
    angles = tuple(float(a) for a in content_angle.detach().to(torch.float32).cpu().reshape(-1))
    idx, inside = _rotation_index(angles, H, str(x.device))
    out = torch.gather(x.reshape(B, C, H * W), 2, idx[:, None, :].expand(B, C, H * W))
    return torch.where(inside, out, torch.zeros((), dtype=x.dtype, device=x.device)).reshape(B, C, H, W)


class PrimitiveNet(nn.Module):
    """Colour + depth trunks and the head of one primitive.

    ``ase(c, d)``: (B, 3, S, S) x 2 normalised -> (B, 64, S/stride, S/stride) post-BN-ReLU ASE.
    ``final``: the 1x1 conv 64 -> 1 without bias (the "final linear layer")."""

    def __init__(self, trunk: str, width: int, densenet_weights: str | None):
        super().__init__()
        self.color_trunk = build_trunk(trunk, width, densenet_weights)
        self.depth_trunk = build_trunk(trunk, width, densenet_weights)
        c = self.color_trunk.out_channels + self.depth_trunk.out_channels
        self.head = nn.Sequential(
            nn.BatchNorm2d(c), nn.ReLU(inplace=True),
            nn.Conv2d(c, ASE_DIM, 1, bias=False),
            nn.BatchNorm2d(ASE_DIM), nn.ReLU(inplace=True),
        )
        self.final = nn.Conv2d(ASE_DIM, 1, 1, bias=False)
        init_weights(self.head)
        init_weights(self.final)

    def ase(self, color: torch.Tensor, depth: torch.Tensor) -> torch.Tensor:
        return self.head(torch.cat([self.color_trunk(color), self.depth_trunk(depth)], dim=1))


def low_res_crop(crop: int, px: int, upsample: int, low_side: int) -> tuple[int, int, int]:
    """(lo, hi, k) for ``QNetwork._to_pixels``: the low-resolution rows lo:hi (of ``low_side``)
    that the centre crop [crop, crop + px) of the x``upsample`` bilinear map reads (its taps plus
    one cell each side), and the crop's offset k in the upsampled lo:hi block. Falls back to every
    row (0, low_side, crop) unless :func:`_crop_is_exact` holds for the shape on this machine."""
    lo = max(0, crop // upsample - 1)
    hi = min(low_side, -(-(crop + px) // upsample) + 1)
    if (lo, hi) != (0, low_side) and not _crop_is_exact(lo, hi, crop, px, upsample, low_side):
        lo, hi = 0, low_side
    return lo, hi, crop - lo * upsample


@functools.lru_cache(maxsize=None)
def _crop_is_exact(lo: int, hi: int, crop: int, px: int, upsample: int, low_side: int, channels: int = ASE_DIM) -> bool:
    """Whether upsampling rows lo:hi only gives the full upsample's crop bit for bit, tried once
    per shape on a random map. In exact arithmetic it always does; torch's CPU kernel rounds some
    output heights differently (seen at 48 px: ~1 ulp), so the shortcut is only taken where it is
    exact here."""
    x = torch.randn(1, channels, low_side, low_side, generator=torch.Generator().manual_seed(0))
    full = F.interpolate(x, scale_factor=upsample, mode="bilinear", align_corners=False)[:, :, crop:crop + px]
    part = F.interpolate(x[:, :, lo:hi], scale_factor=upsample, mode="bilinear", align_corners=False)
    k = crop - lo * upsample
    return torch.equal(part[:, :, k:k + px], full)


class QNetwork(nn.Module):
    """SPOT-Q network for both primitives.

    world_cfg: uses ``heightmap_px`` (px) and ``n_rotations`` (R).
    spotq_cfg: uses ``trunk``, ``trunk_width`` and ``densenet_weights``.
    Inputs are numpy arrays or tensors: colour (px, px, 3) uint8 RGB, depth (px, px, 3) float
    metres [d_t, d_t-1, d_t-2]; batched forms add a leading B. Outputs are on the network's
    device. ``q_maps`` and ``embed`` run under ``torch.no_grad`` with eval-mode BatchNorm (the
    module's train/eval mode is restored afterwards); ``forward_rotation`` keeps gradients and
    uses whatever mode the module is in.
    """

    def __init__(self, world_cfg: WorldCfg, spotq_cfg: SpotQCfg):
        super().__init__()
        if spotq_cfg.trunk not in INPUT_ZOOM:
            raise ValueError(f"unknown spotq.trunk {spotq_cfg.trunk!r}; valid: {', '.join(INPUT_ZOOM)}")
        self.px = int(world_cfg.heightmap_px)
        self.n_rotations = int(world_cfg.n_rotations)
        self.trunk_name = spotq_cfg.trunk
        self.nets = nn.ModuleDict({p: PrimitiveNet(spotq_cfg.trunk, spotq_cfg.trunk_width, spotq_cfg.densenet_weights)
                                   for p in PRIMITIVES})
        self.stride = int(self.nets["grasp"].color_trunk.stride)
        self.zoom = INPUT_ZOOM[spotq_cfg.trunk]
        if self.stride % self.zoom:
            raise ValueError(f"trunk stride {self.stride} is not a multiple of the input zoom {self.zoom}")
        self.upsample = self.stride // self.zoom
        self.side = padded_side(self.px, self.zoom, self.stride)           # S, zoomed padded input
        self.out_side = self.side // self.zoom                             # after upsampling
        if (self.side - self.zoom * self.px) % 2 or (self.out_side - self.px) % 2:
            raise ValueError(f"heightmap_px={self.px} cannot be padded symmetrically for stride {self.stride}")
        self.crop = (self.out_side - self.px) // 2
        self._low_rows = low_res_crop(self.crop, self.px, self.upsample, self.side // self.stride)
        self.config = {"world": asdict(world_cfg), "spotq": asdict(spotq_cfg)}
        self.register_buffer("color_mean", torch.tensor(COLOR_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("color_std", torch.tensor(COLOR_STD).view(1, 3, 1, 1), persistent=False)

    @classmethod
    def from_profile(cls, profile) -> "QNetwork":
        """``QNetwork(profile.world, profile.spotq)``."""
        return cls(profile.world, profile.spotq)

    # ---------------------------------------------------------------- helpers
    @property
    def device(self) -> torch.device:
        return next(self.parameters()).device

    def _net(self, primitive: str) -> PrimitiveNet:
        if primitive not in self.nets:
            raise ValueError(f"unknown primitive {primitive!r}; valid: {', '.join(PRIMITIVES)}")
        return self.nets[primitive]

    def _angles(self, rots: Sequence[int] | torch.Tensor) -> torch.Tensor:
        r = torch.as_tensor(rots, dtype=torch.long).reshape(-1)
        if r.numel() and (int(r.min()) < 0 or int(r.max()) >= self.n_rotations):
            raise ValueError(f"rotation indices must be in 0..{self.n_rotations - 1}; got {r.tolist()}")
        return torch.tensor([rotation_angle(int(i), self.n_rotations) for i in r], dtype=torch.float32,
                            device=self.device)

    def prepare(self, color, depth) -> tuple[torch.Tensor, torch.Tensor]:
        """(B, px, px, 3) uint8 colour and float depth (or unbatched) -> two (B, 3, S, S)
        normalised, zoomed, padded tensors (not yet rotated)."""
        c = color if torch.is_tensor(color) else torch.from_numpy(np.ascontiguousarray(color))
        d = depth if torch.is_tensor(depth) else torch.from_numpy(np.ascontiguousarray(depth))
        if c.ndim == 3:
            c, d = c.unsqueeze(0), d.unsqueeze(0)
        shape = (c.shape[0], self.px, self.px, 3)
        if tuple(c.shape) != shape or tuple(d.shape) != shape:
            raise ValueError(f"colour and depth must be (B, {self.px}, {self.px}, 3) or ({self.px}, {self.px}, 3); "
                             f"got {tuple(c.shape)} and {tuple(d.shape)}")
        if c.dtype != torch.uint8:
            raise ValueError(f"colour must be uint8 RGB 0..255; got {c.dtype}")
        c = c.to(self.device).permute(0, 3, 1, 2).float() / 255.0
        d = d.to(self.device).permute(0, 3, 1, 2).float()
        if self.zoom > 1:
            c = F.interpolate(c, scale_factor=self.zoom, mode="nearest")
            d = F.interpolate(d, scale_factor=self.zoom, mode="nearest")
        pad = (self.side - self.zoom * self.px) // 2
        c = F.pad(c, (pad, pad, pad, pad))
        d = F.pad(d, (pad, pad, pad, pad))
        return (c - self.color_mean) / self.color_std, (d - DEPTH_MEAN_M) / DEPTH_STD_M

    def _ase_rotated_back(self, net: PrimitiveNet, c: torch.Tensor, d: torch.Tensor,
                          angles: torch.Tensor) -> torch.Tensor:
        """Normalised (B, 3, S, S) inputs + (B,) angles -> (B, 64, S/stride, S/stride) ASE in the
        heightmap's orientation (rotated in by -angle, out by +angle)."""
        ase = net.ase(rotate(c, -angles), rotate(d, -angles))
        return rotate(ase, angles)

    def _to_pixels(self, x: torch.Tensor) -> torch.Tensor:
        """(B, C, S/stride, S/stride) -> bilinear x(stride/zoom) -> centre crop (B, C, px, px).

        Only the low-resolution rows the crop reads are upsampled (``self._low_rows``): with
        align_corners=False an output row's source rows and weights depend on its index alone, so
        cropping rows first by whole cells, one cell of margin kept, gives the same values bit for
        bit (tests/test_spotq_network.py). Columns are not cropped: the kernel vectorises along
        them, and a shifted column start could move values between its vector and scalar paths."""
        lo, hi, k = self._low_rows
        x = F.interpolate(x[:, :, lo:hi], scale_factor=self.upsample, mode="bilinear", align_corners=False)
        c = self.crop
        return x[:, :, k:k + self.px, c:c + self.px]

    def _rotations(self, rotations: Iterable[int] | None) -> list[int]:
        return list(range(self.n_rotations)) if rotations is None else [int(r) for r in rotations]

    def _chunks(self, color, depth, primitive: str, rotations):
        """Yield (rot list, rotated-back low-res ASE) chunks for one observation, no grad, eval BN."""
        net = self._net(primitive)
        c, d = self.prepare(color, depth)
        if c.shape[0] != 1:
            raise ValueError("q_maps / embed take one observation; use forward_rotation for batches")
        rots = self._rotations(rotations)
        step = (INFER_CHUNK_CPU if self.device.type == "cpu" else INFER_CHUNK)[self.trunk_name]
        for i in range(0, len(rots), step):
            chunk = rots[i:i + step]
            n = len(chunk)
            yield chunk, self._ase_rotated_back(net, c.expand(n, -1, -1, -1), d.expand(n, -1, -1, -1),
                                                self._angles(chunk))

    # ---------------------------------------------------------------- public API
    def q_maps(self, color, depth, primitive: str, rotations: Iterable[int] | None = None) -> torch.Tensor:
        """Q values of one observation: (len(rotations) or R, px, px) float32 (no grad, eval BN)."""
        was_training = self.training
        self.eval()
        try:
            with torch.no_grad():
                net = self._net(primitive)
                out = [self._to_pixels(net.final(ase))[:, 0]
                       for _, ase in self._chunks(color, depth, primitive, rotations)]
        finally:
            self.train(was_training)
        return torch.cat(out, 0) if out else torch.zeros(0, self.px, self.px, device=self.device)

    def embed(self, color, depth, primitive: str, rotations: Iterable[int] | None = None) -> torch.Tensor:
        """ASEs of one observation: (len(rotations) or R, px, px, 64) float32 (no grad, eval BN).

        The paper profile's full map is 16 x 224 x 224 x 64 x 4 B = 205 MB per primitive."""
        was_training = self.training
        self.eval()
        try:
            with torch.no_grad():
                out = [self._to_pixels(ase).permute(0, 2, 3, 1)
                       for _, ase in self._chunks(color, depth, primitive, rotations)]
        finally:
            self.train(was_training)
        return torch.cat(out, 0) if out else torch.zeros(0, self.px, self.px, ASE_DIM, device=self.device)

    def final_weight(self, primitive: str) -> torch.Tensor:
        """(64,) weights of the final 1x1 conv: Q(p) = ASE(p) @ final_weight (detached copy)."""
        return self._net(primitive).final.weight.detach().reshape(ASE_DIM).clone()

    def forward_rotation(self, color_batch, depth_batch, primitive: str, rot_batch) -> torch.Tensor:
        """Training forward: (B, px, px, 3) colour and depth, (B,) rotation indices ->
        (B, px, px) Q maps of each sample's own rotation, with gradients."""
        net = self._net(primitive)
        c, d = self.prepare(color_batch, depth_batch)
        angles = self._angles(rot_batch)
        if angles.shape[0] != c.shape[0]:
            raise ValueError(f"rot_batch has {angles.shape[0]} entries for a batch of {c.shape[0]}")
        return self._to_pixels(net.final(self._ase_rotated_back(net, c, d, angles)))[:, 0]

    def forward(self, color_batch, depth_batch, primitive: str, rot_batch) -> torch.Tensor:
        return self.forward_rotation(color_batch, depth_batch, primitive, rot_batch)

    def n_parameters(self) -> int:
        return sum(p.numel() for p in self.parameters())
