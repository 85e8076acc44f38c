"""CNN image encoder (docs/backbone.md §4): stride-1 convs, max-pooling, channel RMSNorm, SiLU."""

from __future__ import annotations

import torch
from torch import Tensor, nn

from phbench.nets.layers import ChannelRMSNorm, init_backbone_


class ConvEncoder(nn.Module):
    """uint8 images -> flat embeddings.

    Shapes: image (B, T, C, H, W) uint8 -> embed (B, T, E), E = depth * mults[-1] * (H / 2^n)^2.
    """

    def __init__(
        self, obs_shape: tuple[int, int, int], depth: int, mults: list[int], kernel: int
    ) -> None:
        super().__init__()
        channels, height, width = obs_shape
        layers: list[nn.Module] = []
        for mult in mults:
            out = depth * mult
            layers += [
                nn.Conv2d(channels, out, kernel, stride=1, padding=kernel // 2),
                nn.MaxPool2d(2),
                ChannelRMSNorm(out),
                nn.SiLU(),
            ]
            channels = out
            height, width = height // 2, width // 2
        self.net = nn.Sequential(*layers)
        init_backbone_(self.net)
        self.out_dim = channels * height * width

    def forward(self, image: Tensor) -> Tensor:
        lead = image.shape[:-3]
        x = image.reshape(-1, *image.shape[-3:])
        x = x.float() / 255.0 - 0.5  # the reference centres images inside the CNN
        # oneDNN's convolutions and max-pooling are ~1.5x faster on CPU in NHWC; the flat
        # embedding below is still in (C, H, W) order.
        x = x.contiguous(memory_format=torch.channels_last)
        return self.net(x).reshape(*lead, -1)
