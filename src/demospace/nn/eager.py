"""Whether a tensor is in plain eager reverse-mode autograd, where hand-picked kernels and autograd
Functions of our own are safe to use, and whether a backward pass wants parameter gradients."""

from __future__ import annotations

import threading
from collections.abc import Iterator
from contextlib import contextmanager

import torch

_state = threading.local()


def plain_autograd(*tensors: torch.Tensor) -> bool:
    """True unless torch.compile is tracing, or one of `tensors` is wrapped by a torch.func transform
    (grad, vmap, jacrev) or carries a forward-mode tangent (jvp). Code that swaps in another kernel or
    a custom autograd Function checks this first and otherwise takes the ordinary path: those
    transforms need formulas (forward-mode, batching, tracing) that the swapped-in path may lack."""
    if torch.compiler.is_compiling():
        return False
    from torch._C._functorch import is_functorch_wrapped_tensor

    return not any(is_functorch_wrapped_tensor(t) or torch.autograd.forward_ad.unpack_dual(t).tangent is not None
                   for t in tensors)


@contextmanager
def input_gradients_only() -> Iterator[None]:
    """Inside: the backward pass being run needs no parameter gradients (e.g. an input-only
    torch.autograd.grad, the JL1 penalty's pass to z), so autograd Functions of ours skip them. torch's
    own ops learn this from the engine; a custom Function is not told (pytorch#174017). Thread-local:
    the engine runs a CPU graph's backward, re-entrant passes included, on the calling thread."""
    previous = getattr(_state, "input_only", False)
    _state.input_only = True
    try:
        yield
    finally:
        _state.input_only = previous


def parameter_gradients_wanted() -> bool:
    """False inside `input_gradients_only`."""
    return not getattr(_state, "input_only", False)
