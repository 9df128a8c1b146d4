"""The trajectory encoders' conv stacks run as channels-last 2-D convolutions (nn/conv.TimeConvStack):
the same values and gradients as Conv1d's own path, and the same weights and state_dict keys."""

from __future__ import annotations

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from torch import nn

import demospace.nn.conv as conv
from demospace.errors import ConfigError
from demospace.models import build_model
from demospace.nn.conv import ConvEncoder, conv_stack
from demospace.nn.timewarp import TemporalEncoder


def _outputs_and_grads(module: nn.Module, x: torch.Tensor, native: bool,
                       monkeypatch: pytest.MonkeyPatch) -> list[torch.Tensor]:
    monkeypatch.setattr(conv, "NATIVE_CONV1D", native)
    module.zero_grad()
    out = module(x)
    outs = list(out) if isinstance(out, tuple) else [out]
    sum(o.sin().sum() for o in outs).backward()
    return [o.detach() for o in outs] + [p.grad.clone() for p in module.parameters()]


@pytest.mark.parametrize("make, steps, channels", [
    (lambda: ConvEncoder(200, 7, 3, (16, 32, 64, 32), (1, 2, 2, 2)), 200, 7),
    (lambda: TemporalEncoder(200, 7), 200, 7),
    (lambda: ConvEncoder(64, 2, 2, (8, 8), (1, 2), activation=nn.Tanh), 64, 2),
], ids=["encoder", "temporal", "tanh"])
def test_channels_last_stack_matches_conv1d(make, steps: int, channels: int,
                                            monkeypatch: pytest.MonkeyPatch) -> None:
    torch.manual_seed(0)
    module = make().double()
    x = torch.randn(5, steps, channels, dtype=torch.float64)
    got = _outputs_and_grads(module, x, False, monkeypatch)
    want = _outputs_and_grads(module, x, True, monkeypatch)
    for a, b in zip(got, want, strict=True):
        assert a.shape == b.shape and torch.allclose(a, b, rtol=1e-12, atol=1e-12)


@settings(max_examples=25, deadline=None)
@given(batch=st.integers(1, 4), steps=st.integers(12, 60), channels=st.integers(1, 5),
       strides=st.lists(st.integers(1, 2), min_size=1, max_size=3), kernel=st.sampled_from([1, 3, 5]))
def test_any_stack_shape_matches_conv1d(batch: int, steps: int, channels: int, strides: list[int],
                                        kernel: int) -> None:
    torch.manual_seed(0)
    widths = [4 + 2 * i for i in range(len(strides))]
    try:
        conv.conv_out_length(steps, strides, kernel)
    except ConfigError:
        return  # too short for these strides
    stack = conv_stack(channels, widths, strides, kernel).double()
    x = torch.randn(batch, steps, channels, dtype=torch.float64)
    try:
        conv.NATIVE_CONV1D = True
        want = stack(x)
    finally:
        conv.NATIVE_CONV1D = False
    assert torch.allclose(stack(x), want, rtol=1e-12, atol=1e-12)


def test_the_stack_keeps_conv1d_weights_and_keys() -> None:
    torch.manual_seed(0)
    model = build_model("timewarp_vae", {"latent_dim": 3, "n_steps": 200, "n_channels": 7})
    keys = [k for k in model.state_dict() if k.startswith(("encoder.convs.", "temporal.convs."))]
    assert "encoder.convs.0.weight" in keys and "temporal.convs.10.bias" in keys
    assert model.encoder.convs[0].weight.shape == (16, 7, 3)  # Conv1d's (out, in, kernel)
    plain = nn.Sequential(*[nn.Conv1d(m.in_channels, m.out_channels, m.kernel_size, m.stride)
                            if isinstance(m, nn.Conv1d) else nn.ReLU() for m in model.encoder.convs])
    plain.load_state_dict(model.encoder.convs.state_dict())  # the same keys and shapes as before


def test_the_stack_refuses_conv1d_options_it_would_ignore() -> None:
    with pytest.raises(ValueError, match="unpadded"):
        conv.TimeConvStack(nn.Conv1d(2, 4, 3, padding=1), nn.ReLU())
    with pytest.raises(ValueError, match="ungrouped"):
        conv.TimeConvStack(nn.Conv1d(2, 4, 3, groups=2))
