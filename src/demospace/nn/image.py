"""2-D convolutional encoder and decoder of dissertation Tables A.2 (64 x 64) and A.3 (16 x 16).

Table A.2 (after disentanglement_lib's conv architecture, every kernel 4 x 4, stride 2):
  encoder  conv [32, 32, 64, 64] -> FC 256 -> two FC heads (mu, logvar) of `latent_dim`
  decoder  FC 256 -> FC 4 x 4 x 64 -> transposed conv [64, 32, 32, c]
Table A.3 (16 x 16 patches, every kernel 3 x 3, stride 2 except the last decoder layer):
  encoder  conv [64, 128] -> FC 128 -> two FC heads
  decoder  FC 128 -> FC 4 x 4 x 64 -> transposed conv [64, 32] (stride 2) -> [c] (stride 1)

ReLU between all layers (A.12). The decoder returns *logits*; the mean image is their
sigmoid, and the Bernoulli loss uses the logits directly (numerically stable).
Images are (B, C, H, W), channels first, values in [0, 1].

Speed: both networks keep their conv weights and activations channels-last in memory
(`MEMORY_FORMAT`; the shapes are unchanged; one-channel images and weights are re-strided too, so
that the first conv's output is channels-last), and the ReLUs work in place (no conv or linear
layer needs its own output for its backward pass). On the CPU that takes oneDNN's fast path for the
convolutions and saves one large allocation and copy per activation (docs/BENCHMARKS.md,
"Image-VAE step"); on a GPU channels-last is the layout tensor cores want. Saved weights are
ordinary contiguous tensors. On the CPU the decoder's image layer takes torch's GEMM kernel
(`ImageLayer`) and its other stride-2 layers the adjoint conv2d's backward (`UpLayer`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch
from torch import nn
from torch.nn import functional as F

from demospace.errors import ConfigError
from demospace.nn.eager import parameter_gradients_wanted, plain_autograd

#: the memory layout of the conv stacks' weights and activations (`set_memory_format` changes it)
MEMORY_FORMAT = torch.channels_last

#: on the CPU, the decoder's image layer (stride 2, one output channel) runs as torch's im2col + GEMM
#: transposed conv rather than oneDNN's (`ImageLayer`); False restores oneDNN's
GEMM_IMAGE_LAYER = True
#: on the CPU, the decoder's other stride-2 transposed convs compute their backward pass as a conv2d
#: (input gradient) and a conv2d weight gradient, rather than oneDNN's transposed-conv backward
#: (`UpLayer`); False restores oneDNN's
SPLIT_UP_BACKWARD = True


@dataclass(frozen=True)
class ImageArchitecture:
    """Layer sizes of one table: conv channels, FC width, decoder channels and strides."""

    kernel: int
    enc_channels: tuple[int, ...]
    fc: int
    dec_start: tuple[int, int, int]  # (channels, height, width) after the decoder's FC layers
    dec_channels: tuple[int, ...]  # transposed-conv output channels before the image layer
    dec_strides: tuple[int, ...]  # strides of every transposed conv, the image layer last


#: image side -> architecture (Table A.2 for 64, Table A.3 for 16)
ARCHITECTURES: dict[int, ImageArchitecture] = {
    64: ImageArchitecture(4, (32, 32, 64, 64), 256, (64, 4, 4), (64, 32, 32), (2, 2, 2, 2)),
    16: ImageArchitecture(3, (64, 128), 128, (64, 4, 4), (64, 32), (2, 2, 1)),
}


def architecture(image_size: int) -> ImageArchitecture:
    """The table for `image_size`, or a ConfigError naming the supported sizes."""
    if image_size not in ARCHITECTURES:
        raise ConfigError(f"image_size: {image_size} has no architecture; use 64 (Table A.2) or 16 (Table A.3).")
    return ARCHITECTURES[image_size]


def _padding(kernel: int) -> tuple[int, int]:
    """(padding, output_padding) that make a stride-2 layer halve / double the size exactly."""
    return (1, 0) if kernel == 4 else (kernel // 2, 1)


#: initial bias of the log-variance head: the JL1-VAE reference code lowers PyTorch's default by 3,
#: so each posterior starts with sigma ~ 0.22 instead of ~ 1 (the decoder sees the encoder's means,
#: not pure noise, from the first step)
LOGVAR_BIAS = -3.0


class ImageEncoder(nn.Module):
    """Strided convs + FC trunk shared by the mean and log-variance heads (section 4.4.2).
    `logvar_bias` is added to the log-variance head's default-initialised bias."""

    def __init__(self, image_size: int, channels: int, latent_dim: int, logvar_bias: float = LOGVAR_BIAS) -> None:
        super().__init__()
        arch = architecture(image_size)
        pad, _ = _padding(arch.kernel)
        layers: list[nn.Module] = []
        c_in, side = channels, image_size
        for c in arch.enc_channels:
            layers += [nn.Conv2d(c_in, c, arch.kernel, stride=2, padding=pad), nn.ReLU(inplace=True)]
            c_in, side = c, side // 2
        layers += [nn.Flatten(), nn.Linear(c_in * side * side, arch.fc), nn.ReLU(inplace=True)]
        self.trunk = nn.Sequential(*layers)
        self.mu = nn.Linear(arch.fc, latent_dim)
        self.logvar = nn.Linear(arch.fc, latent_dim)
        with torch.no_grad():  # no random draw: the initialisation's RNG stream is unchanged
            self.logvar.bias.add_(logvar_bias)
        self.memory_format = MEMORY_FORMAT
        _relayout(self, self.memory_format)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        h = self.trunk(_in_format(x, self.memory_format))
        return self.mu(h), self.logvar(h)


class ImageDecoder(nn.Module):
    """FC layers to a 4 x 4 x 64 map, then transposed convs up to the image; returns logits."""

    def __init__(self, image_size: int, channels: int, latent_dim: int) -> None:
        super().__init__()
        arch = architecture(image_size)
        pad, out_pad = _padding(arch.kernel)
        c0, h0, w0 = arch.dec_start
        self.start = arch.dec_start
        self.fc = nn.Sequential(nn.Linear(latent_dim, arch.fc), nn.ReLU(inplace=True),
                                nn.Linear(arch.fc, c0 * h0 * w0), nn.ReLU(inplace=True))
        layers: list[nn.Module] = []
        c_in = c0
        outs = (*arch.dec_channels, channels)
        for i, (c, s) in enumerate(zip(outs, arch.dec_strides, strict=True)):
            if s == 2:
                conv = ImageLayer if i == len(outs) - 1 else UpLayer
                layers.append(conv(c_in, c, arch.kernel, stride=2, padding=pad, output_padding=out_pad))
            else:
                layers.append(nn.ConvTranspose2d(c_in, c, arch.kernel, stride=1, padding=arch.kernel // 2))
            if i < len(outs) - 1:
                layers.append(nn.ReLU(inplace=True))
            c_in = c
        self.deconv = nn.Sequential(*layers)
        self.memory_format = MEMORY_FORMAT
        _relayout(self, self.memory_format)

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        h = self.fc(z).reshape(z.shape[0], *self.start)
        return self.deconv(_in_format(h, self.memory_format))


def _ours_may_run(layer: nn.ConvTranspose2d, x: torch.Tensor, output_size: list[int] | None) -> bool:
    """Whether a kernel or autograd Function of ours may replace torch's for `layer(x)`: a batched CPU
    input in the layer's dtype, no groups or output size, no autocast, plain eager reverse mode."""
    return (output_size is None and x.device.type == "cpu" and x.dim() == 4 and x.dtype == layer.weight.dtype
            and layer.groups == 1 and not torch.is_autocast_enabled("cpu")
            and plain_autograd(x, layer.weight, *([] if layer.bias is None else [layer.bias])))


class ImageLayer(nn.ConvTranspose2d):
    """The decoder's last, image-producing transposed conv; the same parameters and results as
    nn.ConvTranspose2d. On the CPU, with one output channel, it calls torch's im2col + GEMM kernel
    (`aten.slow_conv_transpose2d`): for the Table A.2 layer (32 -> 1 channels, 32 x 32 -> 64 x 64) its
    forward and backward take 11-12 ms against oneDNN's 17-19 ms (1 thread, batch 64; with 3 output
    channels or stride 1 oneDNN is as fast or faster, docs/BENCHMARKS.md, "Image-VAE step"). That kernel
    has no forward-mode formula and no autocast rule, so under torch.func transforms, forward AD,
    torch.compile and autocast (and for an unbatched input) the layer takes the ordinary path."""

    def forward(self, x: torch.Tensor, output_size: list[int] | None = None) -> torch.Tensor:
        if (GEMM_IMAGE_LAYER and self.out_channels == 1 and self.stride == (2, 2)
                and _ours_may_run(self, x, output_size)):
            return torch.ops.aten.slow_conv_transpose2d(x, self.weight, list(self.kernel_size), self.bias,
                                                        list(self.stride), list(self.padding),
                                                        list(self.output_padding), list(self.dilation))
        return super().forward(x, output_size)


class UpLayer(nn.ConvTranspose2d):
    """A stride-2 transposed conv of the decoder before its image layer; the same parameters and results
    as nn.ConvTranspose2d. A transposed conv is the adjoint of a conv2d with the same weight, so its input
    gradient is that conv2d of the output gradient, and its weight gradient is that conv2d's weight
    gradient with the roles of input and output gradient swapped. On the CPU `_UpConv` computes the
    backward pass that way: for the Table A.2 layers it is faster than oneDNN's transposed-conv backward
    (docs/BENCHMARKS.md, "Image-VAE step"), and oneDNN itself gives bit-identical gradients. Under
    torch.func, forward AD, torch.compile and autocast, without grad mode, off the CPU, and for shapes the
    adjoint does not map back exactly (output_padding, dilation, groups), the layer takes the ordinary path."""

    def forward(self, x: torch.Tensor, output_size: list[int] | None = None) -> torch.Tensor:
        if (SPLIT_UP_BACKWARD and self.dilation == (1, 1) and self.output_padding == (0, 0) and torch.is_grad_enabled()
                and _ours_may_run(self, x, output_size)):
            return _UpConv.apply(x, self.weight, self.bias, self.stride, self.padding)
        return super().forward(x, output_size)


class _UpConv(torch.autograd.Function):
    """conv_transpose2d(x, weight, bias, stride, padding) with the backward pass of `UpLayer`."""

    @staticmethod
    def forward(ctx: Any, x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor | None,
                stride: tuple[int, int], padding: tuple[int, int]) -> torch.Tensor:
        ctx.save_for_backward(x, weight)
        ctx.stride, ctx.padding, ctx.has_bias = stride, padding, bias is not None
        return F.conv_transpose2d(x, weight, bias, stride, padding)

    @staticmethod
    def backward(ctx: Any, grad: torch.Tensor) -> tuple[torch.Tensor | None, ...]:
        x, weight = ctx.saved_tensors
        grad = grad.contiguous(memory_format=_memory_format_of(x))
        need_x, need_w, need_b = ctx.needs_input_grad[:3]
        need_w, need_b = need_w and parameter_gradients_wanted(), need_b and parameter_gradients_wanted()
        grad_x = F.conv2d(grad, weight, None, ctx.stride, ctx.padding) if need_x else None
        grad_w = None
        if need_w:  # the weight gradient of y = conv2d(grad, weight) at output gradient x
            grad_w = torch.ops.aten.convolution_backward(x, grad, weight, None, list(ctx.stride), list(ctx.padding),
                                                         [1, 1], False, [0, 0], 1, [False, True, False])[1]
        grad_b = grad.sum(dim=(0, 2, 3)) if need_b and ctx.has_bias else None
        return grad_x, grad_w, grad_b, None, None


def _memory_format_of(x: torch.Tensor) -> torch.memory_format:
    """channels-last when `x` is laid out so (and not also plainly contiguous), else contiguous."""
    if x.is_contiguous(memory_format=torch.channels_last) and not x.is_contiguous():
        return torch.channels_last
    return torch.contiguous_format


def _relayout(module: nn.Module, memory_format: torch.memory_format) -> None:
    """Lay the module's 4-D (conv) weights out in `memory_format`, in place (what
    ``Module.to(memory_format=...)`` does)."""
    with torch.no_grad():
        for param in module.parameters():
            if param.dim() == 4:
                param.data = param.data.to(memory_format=memory_format)


def _in_format(x: torch.Tensor, memory_format: torch.memory_format) -> torch.Tensor:
    """`x` laid out in `memory_format`; unchanged inside torch.func.vmap (the jvp Jacobian
    estimator), which cannot choose a channels-last layout."""
    try:
        return x.to(memory_format=memory_format)
    except RuntimeError:
        return x


def set_memory_format(module: nn.Module, memory_format: torch.memory_format) -> nn.Module:
    """Switch every image encoder / decoder inside `module` to `memory_format` (weights and the
    activations they produce), e.g. ``torch.contiguous_format`` for the plain NCHW layout."""
    for part in module.modules():
        if isinstance(part, ImageEncoder | ImageDecoder):
            part.memory_format = memory_format
            _relayout(part, memory_format)
    return module
