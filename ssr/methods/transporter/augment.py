"""SE(2) image warps: the rotation copies, the pick-centred crops and the training augmentation.

Sign convention (the one rule every rotation in this package follows):
    An image is indexed (row, col) with col = world x and row = world y (ssr/core/geometry.py).
    "Rotating content by +theta" maps a content point at offset (dcol, drow) from the pivot to
    (dcol cos - drow sin, dcol sin + drow cos), i.e. the world's yaw +theta about +z applied in
    (x, y) = (col, row). So a block of world yaw a shows up, after a +theta warp, as a block of
    world yaw a + theta. No minus sign is needed anywhere (ravens needs one because its rotation
    helper turns the other way).

All warps sample with NEAREST (heights are never blended) through ``torch.nn.functional.grid_sample``
and fill what falls outside the source with a per-channel ``fill`` value.
"""
from __future__ import annotations

import math

import numpy as np
import torch
import torch.nn.functional as F


def warp(img: torch.Tensor, angles: torch.Tensor | float, src_centre, out_hw: tuple[int, int],
         dst_centre, fill: torch.Tensor | float = 0.0) -> torch.Tensor:
    """Rotate content by ``+angles`` about ``src_centre`` and place that point at ``dst_centre``.

    out[b, :, o] = img[b, :, src_centre + R(-angle_b) (o - dst_centre)]   (nearest; fill outside)

    img: (B, C, H, W) or (1, C, H, W) (broadcast over the angles).
    angles: (K,) radians, or a float. K copies come out (K = B when B > 1).
    src_centre, dst_centre: (row, col) pixel coordinates (floats allowed; pixel centres are integers).
    out_hw: (h, w) of the output.
    fill: scalar or (C,) tensor, the value of everything outside the source image.
    Returns (K, C, h, w).
    """
    angles = torch.as_tensor(angles, dtype=img.dtype).reshape(-1)
    k = angles.numel()
    if img.shape[0] not in (1, k):
        raise ValueError(f"warp: batch {img.shape[0]} does not match {k} angles")
    img = img.expand(k, -1, -1, -1) if img.shape[0] == 1 else img
    _, c, h_in, w_in = img.shape
    h, w = out_hw
    rows = torch.arange(h, dtype=img.dtype).view(1, h, 1) - float(dst_centre[0])
    cols = torch.arange(w, dtype=img.dtype).view(1, 1, w) - float(dst_centre[1])
    cos, sin = torch.cos(angles).view(k, 1, 1), torch.sin(angles).view(k, 1, 1)
    # inverse map R(-theta): (dc, dr) -> (c dc + s dr, -s dc + c dr)
    src_col = float(src_centre[1]) + cos * cols + sin * rows
    src_row = float(src_centre[0]) - sin * cols + cos * rows
    grid = torch.stack([(2 * src_col + 1) / w_in - 1, (2 * src_row + 1) / h_in - 1], dim=-1)
    fill_t = torch.as_tensor(fill, dtype=img.dtype).reshape(1, -1, 1, 1)
    if fill_t.shape[1] not in (1, c):
        raise ValueError(f"warp: fill has {fill_t.shape[1]} channels, image has {c}")
    out = F.grid_sample(img - fill_t, grid, mode="nearest", padding_mode="zeros", align_corners=False)
    return out + fill_t


def rotate_about_centre(img: torch.Tensor, angles: torch.Tensor | float, fill=0.0) -> torch.Tensor:
    """(B|1, C, H, W) -> (K, C, H, W): content rotated by +angles about the image centre."""
    h, w = img.shape[-2:]
    centre = ((h - 1) / 2.0, (w - 1) / 2.0)
    return warp(img, angles, centre, (h, w), centre, fill)


def se2_point(rc: tuple[float, float], theta: float, t_rc: tuple[float, float], px: int) -> tuple[float, float]:
    """Where pixel (row, col) goes under the augmentation: rotate by +theta about the image centre, then shift."""
    c0 = (px - 1) / 2.0
    dr, dc = rc[0] - c0, rc[1] - c0
    col = c0 + math.cos(theta) * dc - math.sin(theta) * dr + t_rc[1]
    row = c0 + math.sin(theta) * dc + math.cos(theta) * dr + t_rc[0]
    return row, col


def se2_warp_image(img: np.ndarray, theta: float, t_rc: tuple[float, float]) -> np.ndarray:
    """(px, px, C) array -> the same scene rotated by +theta about the centre, then shifted by t_rc pixels.

    Nearest sampling, zeros outside (the same value as the model's padding). dtype is kept."""
    px = img.shape[0]
    if img.shape[1] != px:
        raise ValueError(f"se2_warp_image needs a square image, got {img.shape}")
    c0 = (px - 1) / 2.0
    x = torch.from_numpy(np.ascontiguousarray(img, dtype=np.float32)).permute(2, 0, 1)[None]
    out = warp(x, float(theta), (c0, c0), (px, px), (c0 + t_rc[0], c0 + t_rc[1]), 0.0)
    return out[0].permute(1, 2, 0).numpy().astype(img.dtype)


def sample_se2(rng: np.random.Generator, px: int, points: list[tuple[int, int]], rot_sigma_deg: float,
               trans_sigma_px: float | None = None, max_tries: int = 1000):
    """Draw (theta rad, (t_row, t_col) px, moved points) keeping every rounded point inside the image.

    theta ~ N(0, rot_sigma_deg), t ~ N(0, trans_sigma_px) per axis (default px / 6, as ravens'
    min(H, W) / 6). Resampled until all points land in [0, px); after max_tries the identity is
    returned (with the points unmoved), which only happens for degenerate inputs.
    """
    sigma_t = px / 6.0 if trans_sigma_px is None else trans_sigma_px
    for _ in range(max_tries):
        theta = float(rng.normal(0.0, math.radians(rot_sigma_deg)))
        t = (float(rng.normal(0.0, sigma_t)), float(rng.normal(0.0, sigma_t)))
        moved = [tuple(int(round(v)) for v in se2_point(p, theta, t, px)) for p in points]
        if all(0 <= r < px and 0 <= c < px for r, c in moved):
            return theta, t, moved
    return 0.0, (0.0, 0.0), [tuple(int(v) for v in p) for p in points]
