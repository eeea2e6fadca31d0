"""Pick (attention) stream: an FCN over rotated copies of the padded scene, one softmax over bins x pixels.

Copy i is the scene rotated by -phi_i (content), so a grasp of yaw phi_i in the scene looks like a
grasp of yaw 0 in the copy; the FCN scores "grasp at yaw 0" per pixel and its output is rotated back
by +phi_i. Hence channel i scores grasping at world yaw phi_i = i * span / n_bins, and rotating the
scene by +theta moves the best bin by +theta (tests/test_transporter_conventions.py).

Logits layout: (n_bins, H, W), flattened row-major, i.e. flat = (bin * H + row) * W + col, the same
(rot, row, col) order as ssr.core.geometry.flat_index.
"""
from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from ssr.methods.transporter.augment import rotate_about_centre


def rotation_pad(side: int, multiple: int = 8) -> int:
    """Pixels of padding per side so that any rotation of a side x side image stays inside,
    with the padded side a multiple of ``multiple`` (the FCN's 1/8 bottleneck)."""
    need = math.ceil(side * math.sqrt(2.0))
    padded = -(-need // multiple) * multiple
    if (padded - side) % 2:
        padded += multiple
    return (padded - side) // 2


class Attention(nn.Module):
    """fcn: any module (K, C, S, S) -> (K, 1, S, S). n_bins rotations evenly over ``span`` radians
    (2*pi in general; pi for a parallel-jaw gripper, whose yaw phi and phi + pi are the same grasp).
    fill: (C,) value of the padding (the normalised value of an empty pixel)."""

    def __init__(self, fcn: nn.Module, n_bins: int, span: float, fill: torch.Tensor | float = 0.0):
        super().__init__()
        if n_bins < 1:
            raise ValueError(f"Attention needs n_bins >= 1, got {n_bins}")
        self.fcn, self.n_bins, self.span = fcn, int(n_bins), float(span)
        self.register_buffer("fill", torch.as_tensor(fill, dtype=torch.float32).reshape(-1), persistent=False)

    def angles(self) -> torch.Tensor:
        """(n_bins,) yaw of each bin in radians."""
        return torch.arange(self.n_bins, dtype=torch.float32) * (self.span / self.n_bins)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """x: (1, C, H, W) normalised scene -> logits (n_bins, H, W)."""
        if x.dim() != 4 or x.shape[0] != 1:
            raise ValueError(f"Attention expects one scene (1, C, H, W), got {tuple(x.shape)}")
        _, c, h, w = x.shape
        pad = rotation_pad(max(h, w))
        fill = self.fill.reshape(1, -1, 1, 1).to(x.dtype)
        xp = F.pad(x - fill, (pad, pad, pad, pad)) + fill          # (1, C, S, S)
        ang = self.angles().to(x.dtype)
        copies = rotate_about_centre(xp, -ang, self.fill)            # (n, C, S, S)
        out = self.fcn(copies)                                       # (n, 1, S, S)
        if out.shape[1] != 1 or out.shape[-2:] != copies.shape[-2:]:
            raise ValueError(f"pick FCN must map (n, C, S, S) -> (n, 1, S, S); got {tuple(out.shape)}")
        back = rotate_about_centre(out, ang, 0.0)                    # (n, 1, S, S)
        return back[:, 0, pad:pad + h, pad:pad + w]
