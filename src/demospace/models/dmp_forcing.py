"""The DMP of the TimewarpVAE reference code's "Parametric DMP" baseline, as linear maps.

One scalar channel, velocity-level transformation system (Ijspeert et al. 2002; the
forcing term acts on the velocity, no phase variable, no basis functions), on the
normalised time t in [0, 1]:

    tau z' = alpha (beta (g - y) - z),     tau y' = z + f(t),     z(0) = 0, y(0) = y0.

A demonstration y(t) is parameterised by p = [f(t_0), ..., f(t_{T-1}), y0, g]: the
forcing term's target at every sample time, f = tau y'_demo - z_demo, where y'_demo is
the central-difference velocity and z_demo integrates the z equation along the demo
(y linearly interpolated between samples), y0 = y(t_0) and g = y(t_{T-1}). The rollout
integrates both equations with f linearly interpolated between its samples.

Both maps are linear, so each is a matrix, built once from unit inputs. `demo_parameters`
and `rollout` (the definitions) call `scipy.signal.lsim`, which integrates a linear system
exactly for piecewise-linear inputs (the reference integrated the same equations by Euler
steps of 1e-5, which converge to the same solution); the matrices come from the same
exact first-order-hold step (`_foh_steps`), run for all unit inputs at once, and tests check
that they agree with the lsim definitions. The round trip rollout(parameters(y)) reproduces a
smooth y up to the interpolation error of f, far below the baseline's PCA error.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
from scipy import linalg, signal

#: the reference's constants: alpha_z = 25, beta_z = alpha_z / 4 (critically damped), tau = 1
ALPHA = 25.0
BETA = ALPHA / 4.0
TAU = 1.0


def _times(n_steps: int) -> np.ndarray:
    return np.linspace(0.0, 1.0, n_steps)


def _z_system() -> tuple[np.ndarray, np.ndarray]:
    """z' = A z + B u with u = g - y_demo."""
    return np.array([[-ALPHA / TAU]]), np.array([[ALPHA * BETA / TAU]])


def _yz_system() -> tuple[np.ndarray, np.ndarray]:
    """[y, z]' = A [y, z] + B [f, g]."""
    a = np.array([[0.0, 1.0 / TAU], [-ALPHA * BETA / TAU, -ALPHA / TAU]])
    b = np.array([[1.0 / TAU, 0.0], [0.0, ALPHA * BETA / TAU]])
    return a, b


def _foh_steps(a: np.ndarray, b: np.ndarray, u: np.ndarray, x0: np.ndarray, dt: float) -> np.ndarray:
    """States (batch, T, n) of x' = a x + b u for a batch of inputs u (batch, T, m), linearly
    interpolated between samples, from x0 (batch, n): the exact discretisation lsim uses."""
    n, m = b.shape
    big = np.zeros((n + 2 * m, n + 2 * m))
    big[:n, :n], big[:n, n:n + m], big[n:n + m, n + m:] = a * dt, b * dt, np.eye(m)
    e = linalg.expm(big.T)
    ad, bd1 = e[:n, :n], e[n + m:, :n]
    bd0 = e[n:n + m, :n] - bd1
    x = np.empty((u.shape[0], u.shape[1], n))
    x[:, 0] = x0
    for i in range(1, u.shape[1]):
        x[:, i] = x[:, i - 1] @ ad + u[:, i - 1] @ bd0 + u[:, i] @ bd1
    return x


def demo_parameters(y: np.ndarray) -> np.ndarray:
    """[f (T), y0, g] of one scalar demonstration y (T,): the definition behind `encode_matrix`."""
    t = _times(len(y))
    g = y[-1]
    a, b = _z_system()
    _, z, _ = signal.lsim(signal.StateSpace(a, b, [[1.0]], [[0.0]]), g - y, t, X0=[0.0], interp=True)
    f = TAU * np.gradient(y, t) - z
    return np.concatenate([f, [y[0], g]])


def rollout(p: np.ndarray) -> np.ndarray:
    """The trajectory (T,) of one channel's parameters p = [f (T), y0, g]: the definition behind
    `rollout_matrix`."""
    n_steps = len(p) - 2
    t = _times(n_steps)
    f, y0, g = p[:n_steps], p[n_steps], p[n_steps + 1]
    a, b = _yz_system()
    u = np.stack([f, np.full(n_steps, g)], axis=1)
    _, y, _ = signal.lsim(signal.StateSpace(a, b, [[1.0, 0.0]], [[0.0, 0.0]]), u, t, X0=[y0, 0.0], interp=True)
    return np.asarray(y, dtype=np.float64)


@lru_cache(maxsize=8)
def _matrices(n_steps: int) -> tuple[np.ndarray, np.ndarray]:
    t = _times(n_steps)
    dt = float(t[1] - t[0])
    eye = np.eye(n_steps)  # row j: the unit demonstration e_j
    a, b = _z_system()
    u = (eye[:, -1:] - eye)[:, :, None]  # g - y
    z = _foh_steps(a, b, u, np.zeros((n_steps, 1)), dt)[:, :, 0]
    f = TAU * np.asarray(np.gradient(eye, t, axis=1)) - z
    enc = np.concatenate([f, eye[:, :1], eye[:, -1:]], axis=1).T  # (T + 2, T)
    a, b = _yz_system()
    units = np.eye(n_steps + 2)  # row j: the unit parameter vector e_j
    u = np.stack([units[:, :n_steps], np.repeat(units[:, n_steps + 1:], n_steps, axis=1)], axis=2)
    x0 = np.stack([units[:, n_steps], np.zeros(n_steps + 2)], axis=1)
    ro = _foh_steps(a, b, u, x0, dt)[:, :, 0].T  # (T, T + 2)
    enc.setflags(write=False)
    ro.setflags(write=False)
    return enc, ro


def encode_matrix(n_steps: int) -> np.ndarray:
    """E (T + 2, T) with demo_parameters(y) == E @ y (read-only, cached)."""
    return _matrices(n_steps)[0]


def rollout_matrix(n_steps: int) -> np.ndarray:
    """R (T, T + 2) with rollout(p) == R @ p (read-only, cached)."""
    return _matrices(n_steps)[1]
