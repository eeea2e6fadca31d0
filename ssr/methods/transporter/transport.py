"""Place (transport) stream: rotated pick-centred crops (query) cross-correlated with the scene (key).

For place bin j (relative yaw psi_j = j * 2*pi / n_rot) the scene is rotated by +psi_j about the pick
pixel (NEAREST) and the crop_px x crop_px window whose index (crop_px//2, crop_px//2) is the pick is
taken; the query net maps the crops to features, which are zero-padded by one row and column at the
bottom/right into odd (crop_px+1)^2 kernels whose centre index is crop_px//2. The key net sees the
scene padded by crop_px//2 on every side; a VALID cross-correlation then gives an (H, W) map per bin
whose entry (row, col) lines the kernel centre up with key pixel (row + crop_px//2, col + crop_px//2),
which is unpadded pixel (row, col): the alignment is exact, no resize.

Entry (j, row, col) scores "put the pick point at (row, col) with the picked object turned by +psi_j".
Logits layout (n_rot, H, W), flat = (j * H + row) * W + col.
"""
from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from ssr.methods.transporter.augment import warp


class Transport(nn.Module):
    """key_net, query_net: modules (K, C, h, w) -> (K, D, h, w) with the same D.
    n_rot: relative place rotations evenly over 360 degrees; crop_px: even crop side (pixels)."""

    def __init__(self, key_net: nn.Module, query_net: nn.Module, n_rot: int, crop_px: int,
                 fill: torch.Tensor | float = 0.0):
        super().__init__()
        if crop_px < 2 or crop_px % 2:
            raise ValueError(f"transporter.crop_px={crop_px}: must be even and >= 2")
        if n_rot < 1:
            raise ValueError(f"Transport needs n_rot >= 1, got {n_rot}")
        self.key_net, self.query_net = key_net, query_net
        self.n_rot, self.crop_px = int(n_rot), int(crop_px)
        self.register_buffer("fill", torch.as_tensor(fill, dtype=torch.float32).reshape(-1), persistent=False)

    def angles(self) -> torch.Tensor:
        """(n_rot,) relative yaw of each place bin in radians."""
        return torch.arange(self.n_rot, dtype=torch.float32) * (2 * math.pi / self.n_rot)

    def crops(self, x: torch.Tensor, pick_rc: tuple[int, int]) -> torch.Tensor:
        """x (1, C, H, W) -> (n_rot, C, crop, crop): scene rotated by +psi_j about the pick, cropped there.

        Sampling the unpadded scene with the padding value as fill is the same as padding first."""
        hc = self.crop_px // 2
        return warp(x, self.angles().to(x.dtype), (float(pick_rc[0]), float(pick_rc[1])),
                    (self.crop_px, self.crop_px), (hc, hc), self.fill)

    def kernels(self, x: torch.Tensor, pick_rc: tuple[int, int]) -> torch.Tensor:
        """Query features of the crops, zero-padded bottom/right: (n_rot, D, crop+1, crop+1)."""
        q = self.query_net(self.crops(x, pick_rc))
        return F.pad(q, (0, 1, 0, 1))

    def keys(self, x: torch.Tensor) -> torch.Tensor:
        """Key features of the scene padded by crop/2 per side: (1, D, H + crop, W + crop)."""
        hc = self.crop_px // 2
        fill = self.fill.reshape(1, -1, 1, 1).to(x.dtype)
        return self.key_net(F.pad(x - fill, (hc, hc, hc, hc)) + fill)

    @staticmethod
    def correlate(keys: torch.Tensor, kernels: torch.Tensor) -> torch.Tensor:
        """(1, D, H + crop, W + crop) x (R, D, crop+1, crop+1) -> (R, H, W); VALID, no kernel flip."""
        if keys.shape[1] != kernels.shape[1]:
            raise ValueError(f"key features have {keys.shape[1]} channels, query features {kernels.shape[1]}")
        return F.conv2d(keys, kernels)[0]

    def forward(self, x: torch.Tensor, pick_rc: tuple[int, int]) -> torch.Tensor:
        """x: (1, C, H, W) normalised scene; pick_rc: (row, col) -> logits (n_rot, H, W)."""
        if x.dim() != 4 or x.shape[0] != 1:
            raise ValueError(f"Transport expects one scene (1, C, H, W), got {tuple(x.shape)}")
        out = self.correlate(self.keys(x), self.kernels(x, pick_rc))
        assert out.shape[-2:] == x.shape[-2:], (out.shape, x.shape)
        return out
