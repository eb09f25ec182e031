"""The cost network: the paper's five-layer fully convolutional network, features to cost."""

from __future__ import annotations

import math

import torch
from torch import nn


class CostNet(nn.Module):
    """Five convolutions (5x5, 5x5, 3x3, 3x3, 3x3; replicate padding), ReLU between,
    softplus at the end.

    Input (B, C, H, W) features as stored; they are normalised inside with the training
    statistics held as buffers (so a checkpoint carries them). Output (B, H, W) cost > 0.
    The last bias starts at ``init_cost``: a flat cost above log(number of actions) makes
    the MaxEnt policy head for the goal from the first iteration instead of wandering.
    """

    def __init__(self, channels: int, *, hidden: int = 32, init_cost: float = 3.0,
                 mean: torch.Tensor | None = None, std: torch.Tensor | None = None) -> None:
        super().__init__()
        # replicate padding: with zeros the border cells come out cheaper than the rest, and a
        # plan on the lattice (where a diagonal step costs one cell, like a straight one)
        # then runs along the window's edge at no extra length
        pad = {"padding_mode": "replicate"}
        self.net = nn.Sequential(
            nn.Conv2d(channels, hidden, 5, padding=2, **pad), nn.ReLU(),
            nn.Conv2d(hidden, hidden, 5, padding=2, **pad), nn.ReLU(),
            nn.Conv2d(hidden, hidden, 3, padding=1, **pad), nn.ReLU(),
            nn.Conv2d(hidden, hidden // 2, 3, padding=1, **pad), nn.ReLU(),
            nn.Conv2d(hidden // 2, 1, 3, padding=1, **pad))
        self.register_buffer("mean", torch.zeros(channels) if mean is None else mean.float())
        self.register_buffer("std", torch.ones(channels) if std is None else std.float())
        last = self.net[-1]
        nn.init.normal_(last.weight, std=1e-3)
        nn.init.constant_(last.bias, math.log(math.expm1(init_cost)))

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        x = (features - self.mean[:, None, None]) / self.std.clamp(min=1e-6)[:, None, None]
        if x.device.type == "cpu":
            # channels last: oneDNN's convolutions on the CPU run about 1.3 times as fast
            # forward and backward in this layout (benchmarks/bench_irl.py, "one training
            # step"); the values agree to float32 rounding
            x = x.contiguous(memory_format=torch.channels_last)
        return nn.functional.softplus(self.net(x)).squeeze(1)
