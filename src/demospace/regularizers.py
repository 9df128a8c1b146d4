"""Penalties shared across models, as functions (not methods) so any model can use them."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, cast

import torch

from demospace.device import wide_float
from demospace.nn.eager import input_gradients_only, plain_autograd


def kl_divergence(mu: torch.Tensor, logvar: torch.Tensor) -> torch.Tensor:
    """Per-sample KL(N(mu, exp(logvar)) || N(0, I)) in nats (eq. 1.3 without beta), shape (B,)."""
    return 0.5 * torch.sum(mu.pow(2) + logvar.exp() - 1.0 - logvar, dim=1)


def gaussian_reconstruction(x: torch.Tensor, x_hat: torch.Tensor, sigma2: float) -> torch.Tensor:
    """Eq. 1.2: squared error summed over channels, averaged over trajectories and
    timesteps, divided by the reconstruction variance sigma_R^2."""
    return (x - x_hat).pow(2).sum(dim=-1).mean() / sigma2


def timewarp_penalty(theta: torch.Tensor) -> torch.Tensor:
    """Eq. 3.5: (1/K) sum_j (Theta_j - 1) log Theta_j per trajectory, shape (B,).

    The integral of (phi' - 1) log phi' for a piecewise-linear warp with slopes
    Theta; zero only for the identity warp, and equal for phi and phi^-1 (A.6).
    """
    # a slope that underflowed to 0 would give 0 * log 0 = nan; (Theta - 1) log Theta -> +large, finite
    return ((theta - 1.0) * torch.log(theta.clamp_min(torch.finfo(theta.dtype).tiny))).mean(dim=1)


# --- curvature (CurvVAE, dissertation 2.3.1) -------------------------------------------

#: epsilon of eq. 2.1 (keeps the normalisations finite when two outputs coincide)
CURVATURE_EPS = 1e-10


def shell_directions(n: int, dim: int, radius: float | torch.Tensor,
                     generator: torch.Generator | None = None, dtype: torch.dtype = torch.float32,
                     device: torch.device | str = "cpu") -> torch.Tensor:
    """`n` random vectors uniform on the sphere of `radius` in R^dim, shape (n, dim).

    A (rare) all-zero normal draw would have no direction; it is replaced by a unit vector
    (without a data-dependent branch, so no device synchronisation).
    """
    h = torch.randn(n, dim, generator=generator, dtype=dtype, device=device)
    first = torch.zeros(1, dim, dtype=dtype, device=device)
    first[0, 0] = 1.0
    h = torch.where(h.norm(dim=1, keepdim=True) > 0, h, first)
    return h / h.norm(dim=1, keepdim=True) * radius


def latent_spread(z: torch.Tensor) -> torch.Tensor:
    """sqrt(trace(covariance)) of latent points (N, k): the scale of a point cloud, detached."""
    z = z.detach()
    if z.shape[0] < 2:
        return z.new_tensor(1.0)
    return z.var(dim=0, unbiased=True).sum().sqrt()


def gaussian_latent_points(z: torch.Tensor, n: int, generator: torch.Generator | None = None) -> torch.Tensor:
    """`n` points from the Gaussian fitted (mean, full covariance) to latent points z (N, k),
    detached: the reference code's way of choosing where to measure curvature (it spreads
    the estimate over the region the embeddings occupy, not only onto them)."""
    z = z.detach().to(wide_float(z.device))
    k = z.shape[1]
    mean = z.mean(dim=0)
    centred = z - mean
    # the sample covariance (torch.cov's, written out: torch.cov has no meta-device kernel)
    cov = centred.T @ centred / (z.shape[0] - 1) if z.shape[0] > 1 else z.new_zeros(k, k)
    cov = cov + 1e-8 * torch.eye(k, dtype=z.dtype, device=z.device)
    chol = torch.linalg.cholesky(cov)
    eps = torch.randn(n, k, generator=generator, dtype=z.dtype, device=z.device)
    return (mean + eps @ chol.T).float()


def curvature_penalty(decoder: Callable[[torch.Tensor], torch.Tensor], z: torch.Tensor,
                      radius: float | torch.Tensor = 1e-2, *, eps: float = CURVATURE_EPS,
                      average_denominator: bool = False, detach_z: bool = True,
                      detach_lengths: bool = True, generator: torch.Generator | None = None) -> torch.Tensor:
    """Finite-difference extrinsic curvature of `decoder` along random lines through z
    (eq. 2.1), per point, shape (N,): the squared norm of

        (u+ - u-) / (||g(z+h) - g(z)|| + eps),   u± = normalised forward / backward differences,

    with h uniform on the sphere of `radius` around each z. It is 1/R^2 for a decoder that
    maps lines onto circles of radius R and 0 for an affine decoder.

    - `decoder` maps latents (N, k) to outputs of any shape (N, ...) (flattened here); it is
      called three times, on z - h, z and z + h. For a decoder with a time input pass a
      closure with the times fixed, e.g. ``lambda zz: g(zz, t)``: only z is perturbed
      (section 2.4.2).
    - `average_denominator`: divide by the mean of the forward and backward lengths instead
      of the forward one (the lower-noise variant suggested in 2.3.1).
    - `detach_z` (default, as in the reference code): the penalty trains the decoder only, not
      the encoder that produced z. `detach_lengths` (default, as in the reference code): the
      lengths that normalise the differences are constants in the gradient; the value is
      the same either way.
    - In float32 the estimate has a noise floor of roughly (1e-7 |g| / (radius |g'|))^2 /
      (radius |g'|)^2, so very small radii (1e-3 with |g| ~ 1) read a linear decoder as
      curved by ~0.1; 1e-2 (the default) brings that floor below 1e-5.
    """
    if detach_z:
        z = z.detach()
    h = shell_directions(z.shape[0], z.shape[1], radius, generator, z.dtype, z.device)
    n = z.shape[0]
    g_minus, g_0, g_plus = (decoder(p).reshape(n, -1) for p in (z - h, z, z + h))
    fwd, bwd = g_plus - g_0, g_0 - g_minus
    fwd_len, bwd_len = fwd.norm(dim=1, keepdim=True), bwd.norm(dim=1, keepdim=True)
    if detach_lengths:
        fwd_len, bwd_len = fwd_len.detach(), bwd_len.detach()
    denom = 0.5 * (fwd_len + bwd_len) if average_denominator else fwd_len
    curv = (fwd / (fwd_len + eps) - bwd / (bwd_len + eps)) / (denom + eps)
    return curv.pow(2).sum(dim=1)


#: where the curvature is measured: at the batch's noisy embeddings (the text of 2.3.1) or
#: at points drawn from a Gaussian fitted to them (the reference code)
CURVATURE_POINTS = ("embeddings", "gaussian")


def curvature_loss(decoder: Callable[[torch.Tensor, torch.Tensor | None], torch.Tensor], z: torch.Tensor,
                   t: torch.Tensor | None = None, *, radius: float = 1e-2, relative: bool = False,
                   points: str = "embeddings", n_points: int = 512, average_denominator: bool = False,
                   generator: torch.Generator | None = None) -> torch.Tensor:
    """The CurvVAE term for a batch: mean of `curvature_penalty` over the curvature points.

    `decoder(zz, tt)` maps latents (N, k) and times (N,) (None when `t` is None: a decoder
    without a time input) to outputs (N, ...). The times are held fixed while z is perturbed.
    `points`: "embeddings" measures at the noisy embeddings z (with their times t);
    "gaussian" at `n_points` draws from a Gaussian fitted to z, each with a time uniform in
    [0, 1]. `relative`: the shell radius is `radius` times the spread of z
    (sqrt of the trace of its covariance), as in the reference notebooks.
    """
    if points not in CURVATURE_POINTS:
        raise ValueError(f"points must be one of {CURVATURE_POINTS}, got {points!r}")
    if points == "gaussian":
        pts = gaussian_latent_points(z, n_points, generator)
        times = None if t is None else torch.rand(n_points, generator=generator, dtype=z.dtype, device=z.device)
    else:
        pts, times = z, (None if t is None else t.detach())
    r = radius * latent_spread(z) if relative else radius
    return curvature_penalty(lambda zz: decoder(zz, times), pts, r, average_denominator=average_denominator,
                             generator=generator).mean()


# --- generator Jacobian (JL1-VAE, dissertation chapter 4) ------------------------------

#: how J_g(z) is obtained: forward differences along every latent (A.12), forward-mode
#: Jacobian-vector products along every latent, or an unbiased estimate from k random columns
JACOBIAN_METHODS = ("fd", "jvp", "sampled")
#: the entrywise norm of J_g: L1 (JL1-VAE, eq. 4.2) or the sum of squares (the JL2-VAE of A.13)
JACOBIAN_NORMS = ("l1", "l2")
#: epsilon of the A.12 finite differences (the reference implementation's value)
JACOBIAN_FD_EPS = 1e-3
#: the detached "fd" / "sampled" penalty reuses the output's decoder call for its base point (False:
#: a call of its own, as before 2026-12-20; the same gradients, kept for benchmarks/image_step_speed.py)
SHARE_BASE_CALL = True


def unit_directions(batch: int, dim: int, dtype: torch.dtype = torch.float32,
                    device: torch.device | str = "cpu") -> torch.Tensor:
    """All `dim` latent unit vectors for every sample, shape (batch, dim, dim)."""
    return torch.eye(dim, dtype=dtype, device=device).expand(batch, dim, dim)


def sampled_directions(batch: int, dim: int, k: int, generator: torch.Generator | None = None,
                       dtype: torch.dtype = torch.float32, device: torch.device | str = "cpu") -> torch.Tensor:
    """k distinct random latent unit vectors per sample (uniform without replacement), (batch, k, dim).

    The columns J e_i along them, summed and scaled by dim / k, are an unbiased estimate of the
    sum over all columns (the sampled estimator suggested in section 5.2)."""
    if not 1 <= k <= dim:
        raise ValueError(f"k must be in 1..{dim}, got {k}")
    idx = torch.rand(batch, dim, generator=generator, device=device).argsort(dim=1)[:, :k]
    return torch.nn.functional.one_hot(idx, dim).to(dtype)


def jacobian_fd(g: Callable[[torch.Tensor], torch.Tensor], z: torch.Tensor, directions: torch.Tensor,
                eps: float = JACOBIAN_FD_EPS) -> torch.Tensor:
    """Forward-difference columns (g(z + eps v) - g(z)) / eps for each direction v (A.12).

    `z` (B, k), `directions` (B, m, k); one batched call of `g` on the B (m + 1) points;
    differentiable with respect to g's parameters (and to z). Returns (B, m, *out)."""
    return fd_columns(fd_evaluate(g, z, directions, eps), eps)


def fd_evaluate(g: Callable[[torch.Tensor], torch.Tensor], z: torch.Tensor, directions: torch.Tensor,
                eps: float) -> torch.Tensor:
    """g at each z, then at z + eps v for its m directions, in one batched call: (B, m + 1, *out)."""
    b, m, k = directions.shape
    points = torch.cat([z.unsqueeze(1), z.unsqueeze(1) + eps * directions], dim=1).reshape(b * (m + 1), k)
    out = g(points)
    return out.reshape(b, m + 1, *out.shape[1:])


def fd_columns(values: torch.Tensor, eps: float) -> torch.Tensor:
    """Forward-difference columns (B, m, *out) from the outputs (B, m + 1, *out) of `fd_evaluate`."""
    return (values[:, 1:] - values[:, :1]) / eps


def jacobian_jvp(g: Callable[[torch.Tensor], torch.Tensor], z: torch.Tensor,
                 directions: torch.Tensor) -> torch.Tensor:
    """Exact columns J_g(z) v by forward-mode AD (torch.func.jvp, vmapped over the m directions).

    `z` (B, k), `directions` (B, m, k); returns (B, m, *out), differentiable like `jacobian_fd`."""
    from torch.func import jvp, vmap

    cols = vmap(lambda v: jvp(g, (z,), (v,))[1], in_dims=1, out_dims=1)(directions)
    return cols


def _norm(cols: torch.Tensor, norm: str) -> torch.Tensor:
    flat = cols.reshape(cols.shape[0], -1)
    return flat.abs().sum(dim=1) if norm == "l1" else flat.pow(2).sum(dim=1)


def decode_with_jacobian(decoder: Callable[[torch.Tensor], torch.Tensor], z: torch.Tensor, *,
                         method: str = "fd", norm: str = "l1", eps: float = JACOBIAN_FD_EPS,
                         columns: int | None = None, detach: bool = True,
                         mean: Callable[[torch.Tensor], torch.Tensor] | None = None,
                         generator: torch.Generator | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """`decoder(z)` and the per-sample Jacobian penalty ||J_g(z)||, shape (B,), of eq. 4.2.

    g = mean(decoder(.)) is the map from latents to *mean* outputs (e.g. `torch.sigmoid` of an
    image decoder's logits; identity by default), so the returned `decoder(z)` can feed the
    reconstruction term while the penalty measures g.

    - method "fd": all columns by forward differences (A.12); "jvp": all columns by forward-mode
      AD (exact, no eps); "sampled": `columns` (k) random columns per sample by forward
      differences, scaled by latent_dim / k, an unbiased estimate of the "fd" value.
    - norm "l1": sum of |J_ij| (JL1-VAE); "l2": sum of J_ij^2 (JL2-VAE).
    - detach (default, as the reference implementation): the penalty is measured at z.detach(),
      so it trains the decoder only; "fd" and "sampled" still evaluate g(z) once for both the output
      and the penalty's base point (`_fd_sharing_the_base`), so only the moved points are extra
      decoder rows. detach=False differentiates eq. 4.2 literally (its gradient also reaches the
      encoder through z).
    """
    out, pen = _jacobian(decoder, z, method, norm, eps, columns, detach, mean, generator, want_output=True)
    assert out is not None
    return out, pen


def jacobian_penalty(decoder: Callable[[torch.Tensor], torch.Tensor], z: torch.Tensor, *, method: str = "fd",
                     norm: str = "l1", eps: float = JACOBIAN_FD_EPS, columns: int | None = None,
                     detach: bool = True, mean: Callable[[torch.Tensor], torch.Tensor] | None = None,
                     generator: torch.Generator | None = None) -> torch.Tensor:
    """The per-sample penalty of `decode_with_jacobian` alone, (B,), for models whose
    reconstruction does not go through `decoder(z)` (e.g. TimewarpVAE's warped times)."""
    return _jacobian(decoder, z, method, norm, eps, columns, detach, mean, generator, want_output=False)[1]


def _jacobian(decoder: Callable[[torch.Tensor], torch.Tensor], z: torch.Tensor, method: str, norm: str,
              eps: float, columns: int | None, detach: bool, mean: Callable[[torch.Tensor], torch.Tensor] | None,
              generator: torch.Generator | None, want_output: bool) -> tuple[torch.Tensor | None, torch.Tensor]:
    if method not in JACOBIAN_METHODS:
        raise ValueError(f"method must be one of {JACOBIAN_METHODS}, got {method!r}")
    if norm not in JACOBIAN_NORMS:
        raise ValueError(f"norm must be one of {JACOBIAN_NORMS}, got {norm!r}")
    mean = mean or (lambda out: out)
    b, dim = z.shape
    if method == "sampled":
        k = columns or 1
        directions = sampled_directions(b, dim, k, generator, z.dtype, z.device)
        scale = dim / k
    else:
        directions, scale = unit_directions(b, dim, z.dtype, z.device), 1.0
    at = z.detach() if detach else z
    out: torch.Tensor | None = None
    if method == "jvp":
        from torch.func import jvp, vmap

        def both(zz: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
            o = decoder(zz)
            return mean(o), o

        if detach:
            out = decoder(z) if want_output else None
            cols = jacobian_jvp(lambda zz: mean(decoder(zz)), at, directions)
        else:  # the primal pass is the reconstruction's; only the tangents are extra

            def column(v: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
                # has_aux=True: (primal, tangent, aux); torch types the result as a 2- or 3-tuple
                _, tangent, out_z = cast(tuple[Any, torch.Tensor, torch.Tensor],
                                         jvp(both, (at,), (v,), has_aux=True))
                return tangent, out_z

            # out_dims None: the output is not batched (torch's out_dims_t alias leaves None out)
            cols, out = vmap(column, in_dims=1, out_dims=(1, None))(directions)  # type: ignore[arg-type]
        return out, scale * _norm(cols, norm)
    if detach and want_output:
        # under compile, torch.func or forward AD the sharing does not hold: its re-entrant backward would
        # break a compiled graph into pieces, and the detached copy would drop a transform's tangents
        penalty = _fd_sharing_the_base if SHARE_BASE_CALL and plain_autograd(z) else _fd_separate_base
        return penalty(decoder, z, directions, eps, scale, norm, mean)
    raw = fd_evaluate(decoder, at, directions, eps)  # z (or z.detach()) is the first of the m + 1 points
    if not detach:
        out = raw[:, 0]
    return out, scale * _norm(fd_columns(mean(raw), eps), norm)


def _fd_sharing_the_base(decoder: Callable[[torch.Tensor], torch.Tensor], z: torch.Tensor, directions: torch.Tensor,
                         eps: float, scale: float, norm: str, mean: Callable[[torch.Tensor], torch.Tensor]
                         ) -> tuple[torch.Tensor, torch.Tensor]:
    """decoder(z) and the detached penalty with one decoder call for both g(z) and the penalty's base point.

    g(z) and g(z.detach()) have the same value; they differ only in where their gradients go. The decoder
    runs once at a detached copy of z; the penalty reads that output, so its gradient trains the decoder
    only, and the reconstruction's copy (`_EncoderGradient`) also sends its own gradient on to z. This
    saves the base point's forward and weight-gradient passes (B of the B (m + 2) decoder rows); the same
    gradients as a separate call, to float rounding (tests/test_jacobian.py)."""
    b, m, k = directions.shape
    at = z.detach()
    if torch.is_grad_enabled() and z.requires_grad:
        at = at.requires_grad_()
        base = decoder(at)
        out = _EncoderGradient.apply(base, at, z)
    else:
        out = base = decoder(at)
    moved = decoder((at.detach().unsqueeze(1) + eps * directions).reshape(b * m, k))
    moved = moved.reshape(b, m, *moved.shape[1:])
    cols = (mean(moved) - mean(base).unsqueeze(1)) / eps
    return out, scale * _norm(cols, norm)


def _fd_separate_base(decoder: Callable[[torch.Tensor], torch.Tensor], z: torch.Tensor, directions: torch.Tensor,
                      eps: float, scale: float, norm: str, mean: Callable[[torch.Tensor], torch.Tensor]
                      ) -> tuple[torch.Tensor, torch.Tensor]:
    """The same as `_fd_sharing_the_base` written out: decoder(z), then g(z.detach()) and the moved
    points in a call of their own (B more decoder rows); the reference for tests and benchmarks."""
    raw = fd_evaluate(decoder, z.detach(), directions, eps)
    return decoder(z), scale * _norm(fd_columns(mean(raw), eps), norm)


class _EncoderGradient(torch.autograd.Function):
    """Identity on `base` = decoder(at), `at` a detached copy of `z`: the gradient reaching the output
    flows into the decoder's graph as usual, and its vector-Jacobian product with that graph (a
    re-entrant, input-only backward pass) goes to `z`. Other users of `base` (the detached penalty)
    send nothing to `z`."""

    @staticmethod
    def forward(ctx: Any, base: torch.Tensor, at: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        ctx.save_for_backward(base, at)
        return base.view_as(base)

    @staticmethod
    def backward(ctx: Any, grad: torch.Tensor) -> tuple[torch.Tensor, None, torch.Tensor]:
        if torch.is_grad_enabled():  # create_graph=True: the detached copy has cut z's second-order terms
            raise RuntimeError("the JL1 penalty's shared decoder call has no higher-order gradients; set "
                               "demospace.regularizers.SHARE_BASE_CALL = False to differentiate this loss twice.")
        base, at = ctx.saved_tensors
        with input_gradients_only():  # the decoder's parameters get theirs in the main pass
            (grad_z,) = torch.autograd.grad(base, at, grad, retain_graph=True)
        return grad, None, grad_z
