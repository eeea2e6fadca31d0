"""ResNet43-8s-style hourglass FCN (no BatchNorm), input normalisation, and the full TransporterNet.

Layout of every score map: (bins, H, W), flattened row-major = ssr.core.geometry.flat_index order
(rot, row, col). Rotation conventions: see augment.py (content rotation +theta == world yaw +theta).
"""
from __future__ import annotations

import math

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from ssr.core.geometry import flat_index, nearest_rotation, rotation_angle, unflat_index
from ssr.methods.transporter.attention import Attention
from ssr.methods.transporter.transport import Transport

# ravens utils.preprocess constants: colour in [0, 1] (all three channels), height in metres.
COLOR_MEAN, COLOR_STD = 0.18877631, 0.07276466
HEIGHT_MEAN, HEIGHT_STD = 0.00509261, 0.00903967
FORMAT = "transporter-v1"  # checkpoint payload format tag
IN_CHANNELS = 6
PLACE_DIM = 3  # feature channels of the key and query nets (ravens' output_dim = kernel_dim = 3)
# normalised value of an empty pixel (colour 0, height 0): the padding and warp fill value
FILL = torch.tensor([-COLOR_MEAN / COLOR_STD] * 3 + [-HEIGHT_MEAN / HEIGHT_STD] * 3)


def preprocess(color: np.ndarray, height: np.ndarray) -> torch.Tensor:
    """color (px, px, 3) uint8 + height (px, px) float metres -> (1, 6, px, px) float32 normalised:
    channels 0-2 colour, 3-5 the current height repeated three times."""
    if color.ndim != 3 or color.shape[-1] != 3 or height.shape != color.shape[:2]:
        raise ValueError(f"preprocess needs color (px, px, 3) and height (px, px); got {color.shape}, {height.shape}")
    c = (torch.from_numpy(np.asarray(color, dtype=np.float32)) / 255.0 - COLOR_MEAN) / COLOR_STD
    h = (torch.from_numpy(np.asarray(height, dtype=np.float32)) - HEIGHT_MEAN) / HEIGHT_STD
    x = torch.cat([c, h[..., None].expand(-1, -1, 3)], dim=-1)
    return x.permute(2, 0, 1).unsqueeze(0).contiguous()


def _conv(cin: int, cout: int, k: int, stride: int = 1) -> nn.Conv2d:
    conv = nn.Conv2d(cin, cout, k, stride=stride, padding=k // 2)
    nn.init.xavier_uniform_(conv.weight)  # Keras glorot-uniform kernels, zero biases
    nn.init.zeros_(conv.bias)
    return conv


class Bottleneck(nn.Module):
    """1x1 (stride) -> 3x3 -> 1x1 residual block with a 1x1 projection shortcut (ravens' ConvBlock,
    project=True) or an identity shortcut (IdentityBlock). relu=False leaves the sum linear."""

    def __init__(self, cin: int, f: tuple[int, int, int], stride: int = 1, relu: bool = True, project: bool = True):
        super().__init__()
        self.c1, self.c2, self.c3 = _conv(cin, f[0], 1, stride), _conv(f[0], f[1], 3), _conv(f[1], f[2], 1)
        if not project and (stride != 1 or cin != f[2]):
            raise ValueError("an identity shortcut needs stride 1 and matching channels")
        self.short = _conv(cin, f[2], 1, stride) if project else None
        self.relu = relu

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = self.c3(F.relu(self.c2(F.relu(self.c1(x)))))
        y = y + (x if self.short is None else self.short(x))
        return F.relu(y) if self.relu else y


class HourglassFCN(nn.Module):
    """ResNet43-8s: (K, in_ch, H, W) -> (K, out_ch, H, W) linear logits, any H, W (upsampling goes
    back to the exact encoder sizes). Channels 64, 128, 256, 512 (1/8), 256, 128, 64, 16 times
    width_mult (at least 4); 57 convolutions, no BatchNorm."""

    def __init__(self, in_ch: int, out_ch: int, width_mult: float = 1.0):
        super().__init__()
        if width_mult <= 0:
            raise ValueError(f"width_mult={width_mult}: must be > 0")
        ch = lambda c: max(4, int(round(c * width_mult)))  # noqa: E731
        c64, c128, c256, c512, c16 = ch(64), ch(128), ch(256), ch(512), ch(16)

        def pair(cin, c, stride=1, f=None, relu=True):
            f = f or (c, c, c)
            return nn.Sequential(Bottleneck(cin, f, stride, relu), Bottleneck(f[2], f, 1, relu, project=False))

        self.stem = _conv(in_ch, c64, 3)
        self.enc = nn.ModuleList([pair(c64, c64), pair(c64, c128, 2), pair(c128, c256, 2), pair(c256, c512, 2)])
        self.mid = pair(c512, c256)
        self.dec = nn.ModuleList([pair(c256, c128), pair(c128, c64), pair(c64, c16, f=(c16, c16, out_ch), relu=False)])

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        sizes = []
        x = F.relu(self.stem(x))
        for stage in self.enc:
            sizes.append(x.shape[-2:])
            x = stage(x)
        x = self.mid(x)
        for stage, size in zip(self.dec, reversed(sizes[1:])):
            x = stage(F.interpolate(x, size=tuple(size), mode="bilinear", align_corners=False))
        return x


class TransporterModel(nn.Module):
    """Pick attention + place transport for a px x px scene and a world with n_world_rot yaws.

    Pick bins: n_pick_rot yaws evenly over 360 deg; with grasp_symmetric (parallel-jaw gripper, even
    n_pick_rot) only the first half [0, 180) is scored, because yaw phi and phi + 180 are the same grasp.
    Place bins: n_place_rot relative yaws over 360 deg; executed place yaw = executed grasp yaw + bin yaw.
    Networks may be injected (tests); by default three HourglassFCN(6, ., width_mult).
    """

    def __init__(self, px: int, n_world_rot: int, n_pick_rot: int, n_place_rot: int, crop_px: int,
                 width_mult: float = 1.0, grasp_symmetric: bool = True, pick_fcn: nn.Module | None = None,
                 key_net: nn.Module | None = None, query_net: nn.Module | None = None):
        super().__init__()
        self.config = dict(px=int(px), n_world_rot=int(n_world_rot), n_pick_rot=int(n_pick_rot),
                           n_place_rot=int(n_place_rot), crop_px=int(crop_px), width_mult=float(width_mult),
                           grasp_symmetric=bool(grasp_symmetric))
        self.px, self.n_world_rot, self.n_pick_rot, self.n_place_rot = px, n_world_rot, n_pick_rot, n_place_rot
        half = grasp_symmetric and n_pick_rot % 2 == 0
        n_bins, span = (n_pick_rot // 2, math.pi) if half else (n_pick_rot, 2 * math.pi)
        def net(given, out_dim):
            return HourglassFCN(IN_CHANNELS, out_dim, width_mult) if given is None else given

        self.attention = Attention(net(pick_fcn, 1), n_bins, span, FILL)
        self.transport = Transport(net(key_net, PLACE_DIM), net(query_net, PLACE_DIM), n_place_rot, crop_px, FILL)

    @classmethod
    def from_profile(cls, profile, grasp_symmetric: bool = True) -> "TransporterModel":
        t, w = profile.transporter, profile.world
        return cls(w.heightmap_px, w.n_rotations, t.n_pick_rotations, t.n_place_rotations, t.crop_px,
                   t.width_mult, grasp_symmetric)

    @classmethod
    def from_config(cls, cfg: dict) -> "TransporterModel":
        return cls(**cfg)

    # ---- labels (flat indices into the (bins, px, px) maps) ----
    def pick_label(self, rot: int, row: int, col: int, aug_theta: float = 0.0) -> int:
        """World grasp (rot, row, col) in a scene whose content was turned by +aug_theta -> flat pick index.
        The grasp yaw turns with the content: yaw = rot * 360/R_world + aug_theta, snapped to a pick bin."""
        yaw = rotation_angle(rot, self.n_world_rot) + aug_theta
        b = nearest_rotation(yaw, self.n_pick_rot) % self.attention.n_bins
        return flat_index(b, row, col, self.px)

    def place_label(self, pick_rot: int, place_rot: int, row: int, col: int) -> int:
        """Relative bin = place yaw - grasp yaw (unchanged by the augmentation, which turns both)."""
        rel = rotation_angle(place_rot, self.n_world_rot) - rotation_angle(pick_rot, self.n_world_rot)
        return flat_index(nearest_rotation(rel, self.n_place_rot), row, col, self.px)

    # ---- readout ----
    def pick_world_rot(self, pick_bin: int) -> int:
        return nearest_rotation(rotation_angle(pick_bin, self.n_pick_rot), self.n_world_rot)

    def place_world_rot(self, grasp_world_rot: int, place_bin: int) -> int:
        yaw = rotation_angle(grasp_world_rot, self.n_world_rot) + rotation_angle(place_bin, self.n_place_rot)
        return nearest_rotation(yaw, self.n_world_rot)

    def loss(self, x: torch.Tensor, pick_flat: int, pick_rc: tuple[int, int], place_flat: int):
        """Softmax cross-entropy over all pick entries and over all place entries (place conditioned on
        the labelled pick pixel). Returns (pick_loss, place_loss) scalars."""
        lp = self.attention(x).reshape(1, -1)
        lq = self.transport(x, pick_rc).reshape(1, -1)
        return (F.cross_entropy(lp, torch.tensor([pick_flat])), F.cross_entropy(lq, torch.tensor([place_flat])))

    @torch.no_grad()
    def predict(self, x: torch.Tensor) -> dict:
        """Argmax pick, then argmax place conditioned on it.

        Returns {"pick": {rot, row, col, score, bin}, "place": {rot, row, col, score, bin}} with world
        rotation indices and softmax probabilities as scores."""
        lp = self.attention(x)
        pp = torch.softmax(lp.reshape(-1), 0)
        i = int(torch.argmax(pp))
        b, r, c = unflat_index(i, self.px)
        rot = self.pick_world_rot(b)
        lq = self.transport(x, (r, c))
        pq = torch.softmax(lq.reshape(-1), 0)
        j = int(torch.argmax(pq))
        bq, rq, cq = unflat_index(j, self.px)
        return {"pick": dict(rot=rot, row=r, col=c, score=float(pp[i]), bin=b),
                "place": dict(rot=self.place_world_rot(rot, bq), row=rq, col=cq, score=float(pq[j]), bin=bq)}
