"""Pose-machine networks in PyTorch (the ``train`` extra): the paper's CPM and the demo model.

Both are a :class:`PoseMachine` (Wei et al., "Convolutional Pose Machines", CVPR 2016):
a backbone turns the crop into features at 1/8 of its size; stage 1 predicts belief
maps (13 landmarks + background) from the features alone; every later stage sees the
features, the previous stage's beliefs and a Gaussian centre map (the crop is centred
on the animal) and refines them with large kernels, so that it can use the positions
of the other landmarks. Every stage's output is supervised (intermediate supervision);
the exported model returns the last stage only.

:func:`faithful_cpm_config` is the paper's 6-stage model: the VGG-19 front end of the
CPM release (conv1_1 to conv4_7_CPM, 368 px in, 46 x 46 maps), stages of five 7 x 7 and
two 1 x 1 convolutions of 128 channels, no batch norm. :func:`demo_config` is a small
model of the same shape for 2-core CPUs: strided 3 x 3 convolutions with batch norm,
128 px in, 16 x 16 maps, three stages.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from inference.geometry.skeleton import N_LANDMARKS

N_MAPS = N_LANDMARKS + 1  # landmarks, then the background channel
STRIDE = 8


@dataclass(frozen=True)
class PoseMachineConfig:
    """A pose machine's shape.

    ``backbone`` is a sequence of layers: ``("conv", out_channels, kernel, stride)`` or
    ``("pool",)`` (3 x 3 max pool, stride 2); its strides must multiply to 8.
    ``head_channels`` is the width of stage 1's 1 x 1 head; later stages have
    ``stage_layers`` convolutions of ``stage_kernel`` and ``stage_width`` channels, then
    two 1 x 1 convolutions.
    """

    name: str
    input_size: int
    backbone: tuple[tuple, ...]
    head_channels: int
    n_stages: int
    stage_width: int
    stage_kernel: int
    stage_layers: int
    batch_norm: bool
    center_sigma_px: float = 21.0  # the CPM release's centre-map sigma at 368 px

    def __post_init__(self) -> None:
        stride = 1
        for layer in self.backbone:
            stride *= 2 if layer[0] == "pool" else layer[3]
        if stride != STRIDE:
            raise ValueError(f"backbone strides must multiply to {STRIDE}, got {stride}")
        if self.input_size % STRIDE:
            raise ValueError(f"input_size must be a multiple of {STRIDE}, got {self.input_size}")
        if self.n_stages < 1:
            raise ValueError(f"n_stages must be >= 1, got {self.n_stages}")

    @property
    def map_size(self) -> int:
        return self.input_size // STRIDE

    def scaled(self, width: float = 1.0, n_stages: int | None = None) -> PoseMachineConfig:
        """The same design at ``width`` times the channels and another stage count (tests)."""

        def w(c: int) -> int:
            return max(4, round(c * width))

        backbone = tuple(
            layer if layer[0] == "pool" else ("conv", w(layer[1]), layer[2], layer[3])
            for layer in self.backbone
        )
        return dataclasses.replace(
            self,
            backbone=backbone,
            head_channels=w(self.head_channels),
            stage_width=w(self.stage_width),
            n_stages=self.n_stages if n_stages is None else n_stages,
        )


def faithful_cpm_config() -> PoseMachineConfig:
    """The paper's 6-stage CPM (VGG-19 front end, 368 px, 46 x 46 x 14 maps)."""
    vgg = (
        ("conv", 64, 3, 1), ("conv", 64, 3, 1), ("pool",),
        ("conv", 128, 3, 1), ("conv", 128, 3, 1), ("pool",),
        ("conv", 256, 3, 1), ("conv", 256, 3, 1), ("conv", 256, 3, 1), ("conv", 256, 3, 1),
        ("pool",),
        ("conv", 512, 3, 1), ("conv", 512, 3, 1),
        ("conv", 256, 3, 1), ("conv", 256, 3, 1), ("conv", 256, 3, 1), ("conv", 256, 3, 1),
        ("conv", 128, 3, 1),
    )  # fmt: skip
    return PoseMachineConfig(
        name="cpm-6stage-368",
        input_size=368,
        backbone=vgg,
        head_channels=512,
        n_stages=6,
        stage_width=128,
        stage_kernel=7,
        stage_layers=5,
        batch_norm=False,
    )


def demo_config() -> PoseMachineConfig:
    """The demo model: ~1 GFLOP a 128 px crop, three stages."""
    backbone = (
        ("conv", 32, 3, 2),
        ("conv", 32, 3, 1),
        ("conv", 64, 3, 2),
        ("conv", 64, 3, 1),
        ("conv", 128, 3, 2),
        ("conv", 128, 3, 1),
        ("conv", 128, 3, 1),
        ("conv", 128, 3, 1),
    )
    return PoseMachineConfig(
        name="demo-3stage-128",
        input_size=128,
        backbone=backbone,
        head_channels=256,
        n_stages=3,
        stage_width=64,
        stage_kernel=5,
        stage_layers=3,
        batch_norm=True,
        center_sigma_px=21.0 * 128 / 368,
    )


def _conv(cin: int, cout: int, kernel: int, stride: int, batch_norm: bool) -> list[nn.Module]:
    layers: list[nn.Module] = [
        nn.Conv2d(cin, cout, kernel, stride, padding=kernel // 2, bias=not batch_norm)
    ]
    if batch_norm:
        layers.append(nn.BatchNorm2d(cout))
    layers.append(nn.ReLU(inplace=True))
    return layers


class PoseMachine(nn.Module):
    """``forward(image (N, 3, S, S)) -> list of stage belief maps (N, 14, S/8, S/8)``."""

    def __init__(self, config: PoseMachineConfig) -> None:
        super().__init__()
        self.config = config
        bn = config.batch_norm
        layers: list[nn.Module] = []
        channels = 3
        for layer in config.backbone:
            if layer[0] == "pool":
                layers.append(nn.MaxPool2d(3, 2, padding=1))
            else:
                _, cout, kernel, stride = layer
                layers += _conv(channels, cout, kernel, stride, bn)
                channels = cout
        self.backbone = nn.Sequential(*layers)
        features = channels
        self.stage1 = nn.Sequential(
            *_conv(features, config.head_channels, 1, 1, bn),
            nn.Conv2d(config.head_channels, N_MAPS, 1),
        )
        self.stages = nn.ModuleList()
        for _ in range(config.n_stages - 1):
            body: list[nn.Module] = []
            cin = features + N_MAPS + 1
            for _ in range(config.stage_layers):
                body += _conv(cin, config.stage_width, config.stage_kernel, 1, bn)
                cin = config.stage_width
            body += _conv(cin, config.stage_width, 1, 1, bn)
            body.append(nn.Conv2d(config.stage_width, N_MAPS, 1))
            self.stages.append(nn.Sequential(*body))
        size = config.map_size
        centre = (np.arange(size) + 0.5) * STRIDE - 0.5 - (config.input_size - 1) / 2
        g = np.exp(-(centre[:, None] ** 2 + centre[None, :] ** 2) / (2 * config.center_sigma_px**2))
        self.register_buffer("center_map", torch.tensor(g, dtype=torch.float32)[None, None])

    def forward(self, image: torch.Tensor) -> list[torch.Tensor]:
        features = self.backbone(image)
        beliefs = [self.stage1(features)]
        if self.stages:
            centre = self.center_map.expand(image.shape[0], -1, -1, -1)
            for stage in self.stages:
                beliefs.append(stage(torch.cat([features, beliefs[-1], centre], dim=1)))
        return beliefs


class LastStage(nn.Module):
    """The exported graph: ``image -> heatmaps`` of the last stage."""

    def __init__(self, net: PoseMachine) -> None:
        super().__init__()
        self.net = net

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        return self.net(image)[-1]


def count_cost(config: PoseMachineConfig) -> tuple[float, int]:
    """(GFLOP per crop, parameters), counted layer by layer (2 FLOP per multiply-add;
    convolutions only, which are > 99 % of the work)."""
    net = PoseMachine(config)
    macs = 0
    size = config.input_size
    for module in net.backbone:
        if isinstance(module, nn.Conv2d):
            size = (size + 2 * module.padding[0] - module.kernel_size[0]) // module.stride[0] + 1
            macs += _conv_macs(module, size)
        elif isinstance(module, nn.MaxPool2d):
            size = (size + 2 - 3) // 2 + 1
    for stage in [net.stage1, *net.stages]:
        for module in stage:
            if isinstance(module, nn.Conv2d):
                macs += _conv_macs(module, size)
    params = sum(p.numel() for p in net.parameters())
    return 2.0 * macs / 1e9, int(params)


def _conv_macs(conv: nn.Conv2d, out_size: int) -> int:
    k = conv.kernel_size[0] * conv.kernel_size[1]
    return out_size * out_size * k * conv.in_channels // conv.groups * conv.out_channels
