"""1-D convolutional encoder and upsampling decoder of dissertation Table A.1."""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F  # noqa: N812
from torch import nn

from demospace.errors import ConfigError


def conv_out_length(length: int, strides: Sequence[int], kernel: int = 3) -> int:
    """Length after unpadded convolutions with the given strides."""
    if any(s < 1 for s in strides):
        raise ConfigError(f"conv strides {list(strides)}: every stride must be >= 1.")
    for s in strides:
        length = (length - kernel) // s + 1
        if length < 1:
            raise ConfigError(f"trajectories of this length are too short for conv strides "
                              f"{list(strides)} with kernel {kernel}; use more timesteps.")
    return length


class TimeConvStack(nn.Sequential):
    """Unpadded conv1d layers over time on (B, T, D) trajectories, returning the flattened
    features (B, C * L) in Conv1d's (channel, time) order.

    The Conv1d layers (their weights and state_dict keys as usual) run as 2-D convolutions over
    (B, D, 1, T) views. Those views are channels-last in memory, as the trajectories already are
    (time-major), so oneDNN takes its NHWC kernels with no layout copy: the stacks alone run 1.1-1.4x
    faster on the CPU than Conv1d's own path, a whole TimewarpVAE step about 7 % faster
    (docs/BENCHMARKS.md, "Trajectory encoders"). `NATIVE_CONV1D = True` runs
    Conv1d's own path (the same values to float rounding), kept for that benchmark."""

    def __init__(self, *layers: nn.Module) -> None:
        super().__init__(*layers)
        for layer in layers:  # F.conv2d below passes the stride alone
            if isinstance(layer, nn.Conv1d) and (layer.padding != (0,) or layer.dilation != (1,) or layer.groups != 1
                                                 or layer.padding_mode != "zeros"):
                raise ValueError(f"TimeConvStack takes unpadded, undilated, ungrouped Conv1d layers, got {layer}.")

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if NATIVE_CONV1D:
            return super().forward(x.transpose(1, 2)).flatten(1)
        h = x.contiguous().transpose(1, 2).unsqueeze(2)
        last = max((i for i, layer in enumerate(self) if isinstance(layer, nn.Conv1d)), default=-1)
        for i, layer in enumerate(self):
            if isinstance(layer, nn.Conv1d):
                h = F.conv2d(h, layer.weight.unsqueeze(2), layer.bias, stride=(1, layer.stride[0]))
                if i == last:  # to (channel, time) order here, so the last activation's backward
                    h = h.contiguous()  # sees its gradient in its own layout
            else:
                h = layer(h)
        return h.flatten(1)


#: run TimeConvStack's layers as Conv1d does (NCW) instead of as channels-last 2-D convolutions
NATIVE_CONV1D = False


def conv_stack(n_channels: int, channels: Sequence[int], strides: Sequence[int], kernel: int = 3,
               activation: type[nn.Module] = nn.ReLU) -> TimeConvStack:
    """Unpadded conv1d layers over time, each followed by `activation`, as a `TimeConvStack`."""
    if len(channels) != len(strides):
        raise ConfigError(f"conv channels {list(channels)} and strides {list(strides)} need the same length.")
    if any(s < 1 for s in strides):
        raise ConfigError(f"conv strides {list(strides)}: every stride must be >= 1.")
    layers: list[nn.Module] = []
    c_in = n_channels
    for c, s in zip(channels, strides, strict=True):
        layers += [nn.Conv1d(c_in, c, kernel, stride=s), activation()]
        c_in = c
    return TimeConvStack(*layers)


class ConvEncoder(nn.Module):
    """Unpadded conv1d stack over time, flattened into two linear heads (mu, logvar).

    Input (B, T, D) in channels-last trajectory layout.
    """

    def __init__(self, n_steps: int, n_channels: int, latent_dim: int, channels: Sequence[int],
                 strides: Sequence[int], kernel: int = 3, activation: type[nn.Module] = nn.ReLU):
        super().__init__()
        self.convs = conv_stack(n_channels, channels, strides, kernel, activation)
        self.out_length = conv_out_length(n_steps, strides, kernel)
        flat = channels[-1] * self.out_length
        self.mu = nn.Linear(flat, latent_dim)
        self.logvar = nn.Linear(flat, latent_dim)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        h = self.convs(x)
        return self.mu(h), self.logvar(h)


class UpsampleConvDecoder(nn.Module):
    """Linear layer to (channels, T / 2^k), then k blocks of x2 nearest-neighbour
    upsampling + 'same' conv (the reference's stride-free upsampling).

    Output (B, T, n_channels).
    """

    def __init__(self, n_steps: int, n_channels: int, latent_dim: int, fc: int = 800,
                 start_channels: int = 32, channels: Sequence[int] = (20, 20), kernel: int = 3,
                 activation: type[nn.Module] = nn.ReLU):
        super().__init__()
        k = len(channels) + 1
        if n_steps % (2 ** k) or fc % start_channels:
            raise ConfigError(f"the upsampling decoder needs n_steps divisible by {2 ** k} and fc "
                              f"divisible by {start_channels}; got n_steps={n_steps}, fc={fc}.")
        self.start_channels = start_channels
        self.start_length = fc // start_channels
        if self.start_length * 2 ** k != n_steps:
            raise ConfigError(f"decoder fc={fc} gives {self.start_length} x {start_channels}, "
                              f"which upsamples to {self.start_length * 2 ** k} steps, not "
                              f"{n_steps}; set fc = {start_channels * n_steps // 2 ** k}.")
        self.fc = nn.Sequential(nn.Linear(latent_dim, fc), activation())
        layers: list[nn.Module] = []
        c_in = start_channels
        outs = [*channels, n_channels]
        for i, c in enumerate(outs):
            layers += [nn.Upsample(scale_factor=2, mode="nearest"),
                       nn.Conv1d(c_in, c, kernel, padding="same")]
            if i < len(outs) - 1:
                layers.append(activation())
            c_in = c
        self.convs = nn.Sequential(*layers)

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        h = self.fc(z).view(z.shape[0], self.start_channels, self.start_length)
        return self.convs(h).transpose(1, 2)
