"""Convolutional feature trunks for the SPOT-Q network (one per primitive and modality).

Every trunk maps a (B, 3, S, S) normalised image to (B, C, S / stride, S / stride) features and
exposes ``out_channels`` and ``stride``.

- ``small`` (profiles cpu and smoke): a plain conv-BN-ReLU stack with overall stride 4,
  widths w, w, 2w, 2w, 2w, 2w (w = ``spotq.trunk_width``), all 3x3 convs; receptive field
  29 px (20 cm at the cpu profile's 7 mm pixels, four block widths).
- ``densenet121`` (profile paper): DenseNet-121 ``.features`` (Huang et al. 2017; growth 32,
  blocks (6, 12, 24, 16), bottleneck width 4 x growth, compression 0.5, 64-channel stem),
  1024 channels at stride 32, written here from the published structure (no torchvision).

DenseNet-121 weights: random init (Kaiming-normal convs, BN weight 1 / bias 0) unless a local
file is given. The file is a ``torch.save``-d state dict of torchvision's ``densenet121`` (or of
its ``.features``); the keys this module reads are the torchvision names under ``features.``:
``conv0.weight``, ``norm0.{weight,bias,running_mean,running_var,num_batches_tracked}``,
``denseblock{1..4}.denselayer{i}.{norm1,conv1,norm2,conv2}.*``,
``transition{1..3}.{norm,conv}.*`` and ``norm5.*``. ``classifier.*`` is ignored, the legacy
names ``denselayer{i}.norm.1`` etc. of old torchvision files are mapped to ``norm1``, and a
missing or misshapen key raises. Nothing is ever downloaded.
"""
from __future__ import annotations

import re
from collections import OrderedDict
from pathlib import Path

import torch
import torch.nn.functional as F
from torch import nn

TRUNKS = ("small", "densenet121")
# Input zoom (nearest) applied before padding, per trunk. DenseNet's stride-32 features are
# coarse (6.4 cm cells at 2 mm); the original zoomed the heightmap 2x so each cell is 3.2 cm
# and upsampled the output x16. The small trunk's stride 4 needs no zoom.
INPUT_ZOOM = {"small": 1, "densenet121": 2}


def conv_bn_relu(c_in: int, c_out: int, stride: int) -> nn.Sequential:
    """3x3 conv (no bias, 'same' padding) -> BatchNorm -> ReLU; halves the side when stride=2."""
    return nn.Sequential(
        nn.Conv2d(c_in, c_out, 3, stride=stride, padding=1, bias=False),
        nn.BatchNorm2d(c_out),
        nn.ReLU(inplace=True),
    )


class SmallTrunk(nn.Module):
    """Conv-BN-ReLU stack, stride 4: (B, 3, S, S) -> (B, 2w, S/4, S/4)."""

    stride = 4

    def __init__(self, width: int):
        super().__init__()
        if width < 1:
            raise ValueError(f"spotq.trunk_width={width} must be >= 1")
        w = width
        self.layers = nn.Sequential(
            conv_bn_relu(3, w, 1),
            conv_bn_relu(w, w, 2),
            conv_bn_relu(w, 2 * w, 1),
            conv_bn_relu(2 * w, 2 * w, 2),
            conv_bn_relu(2 * w, 2 * w, 1),
            conv_bn_relu(2 * w, 2 * w, 1),
        )
        self.out_channels = 2 * w
        self._folded: tuple = ((), [])   # (parameter versions, [(weight, bias, stride)]) for eval mode
        init_weights(self)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.training or torch.is_grad_enabled():
            return self.layers(x)
        # Inference (eval BatchNorm, no grad: q_maps and embed): each BN folded into its conv,
        # ~1.4x faster on a CPU core; the same function to float rounding (tests/test_spotq_network.py).
        for weight, bias, stride in self._folded_layers():
            x = F.relu_(F.conv2d(x, weight, bias, stride=stride, padding=1))
        return x

    def _folded_layers(self) -> list:
        """[(conv weight * BN scale, BN shift, stride)] per layer, rebuilt whenever an optimiser
        step or a state-dict load has changed a parameter or a running statistic."""
        tensors = [t for block in self.layers for t in (block[0].weight, *block[1].parameters(), *block[1].buffers())]
        versions = tuple((t._version, t.data_ptr()) for t in tensors)
        if versions != self._folded[0]:
            layers = []
            with torch.no_grad():
                for conv, bn, _ in self.layers:
                    scale = bn.weight * torch.rsqrt(bn.running_var + bn.eps)
                    w = conv.weight * scale.reshape(-1, 1, 1, 1)
                    if conv.weight.is_contiguous(memory_format=torch.channels_last):
                        w = w.contiguous(memory_format=torch.channels_last)
                    layers.append((w, bn.bias - bn.running_mean * scale, conv.stride))
            self._folded = (versions, layers)
        return self._folded[1]


class _DenseLayer(nn.Module):
    """BN-ReLU-1x1 conv (bn_size * growth) -> BN-ReLU-3x3 conv (growth); output = [x, new]."""

    def __init__(self, c_in: int, growth: int, bn_size: int):
        super().__init__()
        self.norm1 = nn.BatchNorm2d(c_in)
        self.relu1 = nn.ReLU(inplace=True)
        self.conv1 = nn.Conv2d(c_in, bn_size * growth, 1, bias=False)
        self.norm2 = nn.BatchNorm2d(bn_size * growth)
        self.relu2 = nn.ReLU(inplace=True)
        self.conv2 = nn.Conv2d(bn_size * growth, growth, 3, padding=1, bias=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        # norm1 must not run in place on x: x is also concatenated into the output.
        new = self.conv1(self.relu1(self.norm1(x)))
        new = self.conv2(self.relu2(self.norm2(new)))
        return torch.cat([x, new], dim=1)


class _DenseBlock(nn.Sequential):
    def __init__(self, n_layers: int, c_in: int, growth: int, bn_size: int):
        super().__init__()
        for i in range(n_layers):
            self.add_module(f"denselayer{i + 1}", _DenseLayer(c_in + i * growth, growth, bn_size))


class _Transition(nn.Sequential):
    def __init__(self, c_in: int, c_out: int):
        super().__init__(OrderedDict([
            ("norm", nn.BatchNorm2d(c_in)),
            ("relu", nn.ReLU(inplace=True)),
            ("conv", nn.Conv2d(c_in, c_out, 1, bias=False)),
            ("pool", nn.AvgPool2d(2, stride=2)),
        ]))


class DenseNet121Trunk(nn.Module):
    """DenseNet-121 ``.features``: (B, 3, S, S) -> (B, 1024, S/32, S/32); S a multiple of 32."""

    stride = 32
    GROWTH, BLOCKS, BN_SIZE, STEM, COMPRESSION = 32, (6, 12, 24, 16), 4, 64, 0.5

    def __init__(self, weights: str | None = None):
        super().__init__()
        feats: OrderedDict[str, nn.Module] = OrderedDict([
            ("conv0", nn.Conv2d(3, self.STEM, 7, stride=2, padding=3, bias=False)),
            ("norm0", nn.BatchNorm2d(self.STEM)),
            ("relu0", nn.ReLU(inplace=True)),
            ("pool0", nn.MaxPool2d(3, stride=2, padding=1)),
        ])
        c = self.STEM
        for i, n in enumerate(self.BLOCKS):
            feats[f"denseblock{i + 1}"] = _DenseBlock(n, c, self.GROWTH, self.BN_SIZE)
            c += n * self.GROWTH
            if i < len(self.BLOCKS) - 1:
                feats[f"transition{i + 1}"] = _Transition(c, int(c * self.COMPRESSION))
                c = int(c * self.COMPRESSION)
        feats["norm5"] = nn.BatchNorm2d(c)
        self.features = nn.Sequential(feats)
        self.out_channels = c  # 1024
        init_weights(self)
        if weights:
            self.load_torchvision_weights(weights)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.features(x)

    def load_torchvision_weights(self, path: str) -> None:
        """Load a local torchvision-style DenseNet-121 state dict (see the module docstring)."""
        p = Path(path).expanduser()
        if not p.exists():
            raise FileNotFoundError(
                f"spotq.densenet_weights={path!r} does not exist; give a local torchvision densenet121 "
                "state dict or null for random init (weights are never downloaded)")
        raw = torch.load(p, map_location="cpu", weights_only=True)
        if isinstance(raw, dict) and "state_dict" in raw and isinstance(raw["state_dict"], dict):
            raw = raw["state_dict"]
        self.features.load_state_dict(densenet_feature_keys(raw), strict=True)


_LEGACY = re.compile(r"^(.*denselayer\d+\.(?:norm|relu|conv))\.([12])\.(.+)$")


def densenet_feature_keys(state: dict) -> dict:
    """torchvision densenet121 state dict -> keys of ``DenseNet121Trunk.features``.

    Drops ``classifier.*``, strips ``features.`` and maps legacy ``norm.1`` -> ``norm1``."""
    out = {}
    for key, value in state.items():
        if key.startswith("classifier."):
            continue
        key = key[len("features."):] if key.startswith("features.") else key
        m = _LEGACY.match(key)
        out[m.group(1) + m.group(2) + "." + m.group(3) if m else key] = value
    return out


def init_weights(module: nn.Module) -> None:
    """Kaiming-normal convs, BatchNorm weight 1 and bias 0 (the original's init)."""
    for m in module.modules():
        if isinstance(m, nn.Conv2d):
            nn.init.kaiming_normal_(m.weight)
            if m.bias is not None:
                nn.init.zeros_(m.bias)
        elif isinstance(m, nn.BatchNorm2d):
            nn.init.ones_(m.weight)
            nn.init.zeros_(m.bias)


def build_trunk(name: str, width: int, densenet_weights: str | None = None) -> nn.Module:
    """A new trunk by name ("small" or "densenet121"); unknown names raise listing the valid ones."""
    if name == "small":
        return SmallTrunk(width)
    if name == "densenet121":
        return DenseNet121Trunk(densenet_weights)
    raise ValueError(f"unknown spotq.trunk {name!r}; valid: {', '.join(TRUNKS)}")
