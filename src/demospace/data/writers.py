"""Decoded trajectories (physical units) to a CSV or NPZ file, as `demospace sample` and
`demospace search` write them.

CSV: one row per timestep. A batch (N, T, D) gets a leading ``sample`` column and, with
latents, trailing ``z1..zd`` columns (the latent of that row's sample); a single trajectory
(T, D) is ``time`` + channels only. NPZ: ``trajectories`` (a batch) or ``trajectory`` (one),
``times``, ``z`` (when given) and ``channels``.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from demospace.errors import DemospaceError
from demospace.io_atomic import atomic_path

#: file types `write_trajectories` can write
SUFFIXES = (".csv", ".npz")


def write_trajectories(out: str | Path, times: np.ndarray, trajectories: np.ndarray, channels: Sequence[str],
                       z: np.ndarray | None = None, duration: float | None = None) -> Path:
    """Write `trajectories` ((N, T, D) or (T, D)) sampled at `times` (T,) to `out` (.csv or .npz);
    returns the path. With `duration`, `times` are seconds over that assumed duration, which the
    file states (CSV column ``time_s(duration=4s)``, NPZ ``duration_s`` and ``time_unit``). Any
    other suffix, or shapes that disagree, is a `DemospaceError`."""
    out, traj, times = Path(out), np.asarray(trajectories), np.asarray(times)
    if out.suffix not in SUFFIXES:
        raise DemospaceError(f"--out {out}: use a .csv or .npz file name.")
    single = traj.ndim == 2
    batch = traj[None] if single else traj
    zs = None if z is None else np.asarray(z, dtype=float).reshape(len(batch), -1)
    if batch.ndim != 3 or batch.shape[1] != len(times) or batch.shape[2] != len(channels):
        raise DemospaceError(f"{out}: trajectories of shape {traj.shape} do not match {len(times)} times and "
                             f"{len(channels)} channels.")
    if out.suffix == ".npz":
        arrays = {"trajectory" if single else "trajectories": traj, "times": times}
        if zs is not None:
            arrays["z"] = zs[0] if single else zs
        arrays["channels"] = np.asarray(channels)
        if duration is not None:
            arrays.update(duration_s=np.asarray(float(duration)), time_unit=np.asarray("s"))
        with atomic_path(out) as tmp, tmp.open("wb") as fh:  # the old file stays until the new one is whole
            # numpy's stub lets **kwds fill its `allow_pickle: bool`; every key here names an array
            np.savez(fh, **arrays)  # type: ignore[arg-type]
        return out
    zrows = None if single else zs  # a single trajectory's CSV has no latent columns
    zcols = [] if zrows is None else [f"z{i + 1}" for i in range(zrows.shape[1])]
    with atomic_path(out) as tmp, tmp.open("w") as f:
        time_col = "time" if duration is None else f"time_s(duration={duration:g}s)"
        f.write(",".join([*([] if single else ["sample"]), time_col, *channels, *zcols]) + "\n")
        for k, rows in enumerate(batch):
            lead = "" if single else f"{k},"
            tail = "" if zrows is None else "," + ",".join(f"{v:.6g}" for v in zrows[k])
            for t, vals in zip(times, rows, strict=True):
                f.write(f"{lead}{t:.6f}," + ",".join(f"{v:.8g}" for v in vals) + tail + "\n")
    return out
