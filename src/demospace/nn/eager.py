"""Whether a tensor is in plain eager reverse-mode autograd, where hand-picked kernels and autograd
Functions of our own are safe to use."""

from __future__ import annotations

import torch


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
