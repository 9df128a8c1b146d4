"""Speed of demospace's aligned RMSE against a Python loop over dtw-python.

Workload: 105 trajectories x 200 steps x 7 channels (the size of the fork
dataset of the dissertation), random-walk originals and re-timed noisy
reconstructions, fixed seed. The reference computes the same A-RMSE with one
dtw-python call per trajectory plus NumPy for the per-timestep means.

Reports medians of repeated runs after a warm-up (numba compilation excluded
and timed separately, cold in a subprocess with an empty cache), with the
default numba thread count and with one thread, checks that both A-RMSE values
agree, prints a Markdown table and replaces the "DTW / A-RMSE speed" section of
docs/BENCHMARKS.md.

    .venv/bin/python benchmarks/dtw_speed.py
"""

from __future__ import annotations

import datetime as _dt
import os
import pathlib
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable

import numba
import numpy as np
from _doc import write_section  # noqa: E402

from demospace.metrics import aligned_rmse

N, T, D = 105, 200, 7
ROUNDS = 9  # interleaved rounds; each runs the reference once and ours INNER times
INNER = 3
SEED = 0
TARGET = 20.0
ROOT = pathlib.Path(__file__).resolve().parents[1]


def make_data() -> tuple[np.ndarray, np.ndarray]:
    """Random-walk originals; reconstructions = each original re-timed by a
    random monotone warp, plus noise."""
    rng = np.random.default_rng(SEED)
    x = np.cumsum(rng.normal(scale=0.1, size=(N, T, D)), axis=1)
    t = np.linspace(0.0, 1.0, T)
    y = np.empty_like(x)
    for k in range(N):
        p = rng.uniform(0.7, 1.4)
        s = t**p
        for d in range(D):
            y[k, :, d] = np.interp(s, t, x[k, :, d])
    y += rng.normal(scale=0.02, size=y.shape)
    return x, y


def reference_aligned_rmse(x: np.ndarray, y: np.ndarray, step_pattern: str) -> float:
    """A-RMSE with dtw-python (GPL; benchmark/test only) and NumPy."""
    import dtw

    n, t = x.shape[:2]
    total = 0.0
    for k in range(n):
        al = dtw.dtw(x[k], y[k], dist_method="sqeuclidean", step_pattern=step_pattern)
        sq = np.sum((x[k, al.index1] - y[k, al.index2]) ** 2, axis=1)
        sums = np.bincount(al.index1, weights=sq, minlength=t)
        counts = np.bincount(al.index1, minlength=t)
        total += float(np.sum(sums / counts))
    return float(np.sqrt(total / (n * t)))


def interleaved_medians(
    fns: dict[str, Callable[[], float]], threads: dict[str, int], rounds: int, inner: dict[str, int]
) -> dict[str, tuple[float, float, float]]:
    """Median and minimum wall time and value of each function, measured in interleaved rounds
    (so that load from other processes hits all of them alike), after one
    warm-up call each. ``inner[name]`` calls per round; ``threads[name]`` numba
    threads while it runs."""
    values: dict[str, float] = {}
    times: dict[str, list[float]] = {name: [] for name in fns}
    for name, fn in fns.items():
        numba.set_num_threads(threads[name])
        values[name] = fn()
    for _ in range(rounds):
        for name, fn in fns.items():
            numba.set_num_threads(threads[name])
            for _ in range(inner[name]):
                t0 = time.perf_counter()
                fn()
                times[name].append(time.perf_counter() - t0)
    return {
        name: (statistics.median(times[name]), min(times[name]), values[name]) for name in fns
    }


def cold_compile_seconds() -> float:
    """First-call time of aligned_rmse in a fresh interpreter with an empty numba
    cache: compilation of all the kernels it uses (plus a tiny run)."""
    code = (
        "import time, numpy as np\n"
        "from demospace.metrics import aligned_rmse\n"
        "x = np.zeros((2, 5, 3))\n"
        "t0 = time.perf_counter(); aligned_rmse(x, x, 'symmetric1')\n"
        "print(time.perf_counter() - t0)\n"
    )
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)
        out = subprocess.run([sys.executable, "-c", code], env=env, check=True,
                             capture_output=True, text=True)
    return float(out.stdout.strip().splitlines()[-1])


def main() -> None:
    x, y = make_data()
    default_threads = numba.get_num_threads()

    compile_cold = cold_compile_seconds()
    t0 = time.perf_counter()
    aligned_rmse(x[:1, :5], y[:1, :5])
    first_call = time.perf_counter() - t0  # cache load (or compile) in this process
    aligned_rmse(x[:1, :5], y[:1, :5], "symmetric2")

    load_before = os.getloadavg()
    rows = []
    for step in ("symmetric1", "symmetric2"):
        res = interleaved_medians(
            {
                "ours": lambda s=step: aligned_rmse(x, y, s),
                "ours1": lambda s=step: aligned_rmse(x, y, s),
                "ref": lambda s=step: reference_aligned_rmse(x, y, s),
            },
            threads={"ours": default_threads, "ours1": 1, "ref": default_threads},
            rounds=ROUNDS,
            inner={"ours": INNER, "ours1": INNER, "ref": 1},
        )
        numba.set_num_threads(default_threads)
        (ours, best, v_ours), (ours1, best1, v_ours1) = res["ours"], res["ours1"]
        ref, ref_best, v_ref = res["ref"]
        rel = abs(v_ours - v_ref) / v_ref
        assert v_ours == v_ours1, "the thread count changed the result"
        assert rel < 1e-9, f"A-RMSE disagrees with the reference: {v_ours} vs {v_ref}"
        rows.append((step, ours, ours1, ref, v_ours, v_ref, rel, best, best1, ref_best))
    load_after = os.getloadavg()

    machine = (f"{platform.processor() or platform.machine()}, {os.cpu_count()} CPUs "
               f"({platform.system()} {platform.release()}), Python {platform.python_version()}, "
               f"numpy {np.__version__}, numba {numba.__version__}")
    lines = [
        "## DTW / A-RMSE speed",
        "",
        f"`demospace.metrics.aligned_rmse` on {N} trajectories x {T} steps x {D} channels "
        f"(random walks re-timed by random warps + noise, seed {SEED}) against a Python loop "
        "over dtw-python (`dtw.dtw(..., dist_method='sqeuclidean')`) computing the same A-RMSE. "
        f"Medians of {ROUNDS * INNER} (ours) / {ROUNDS} (reference) runs after a warm-up, "
        "interleaved in rounds so that background load hits both alike; "
        "numba compilation excluded.",
        "",
        "| step pattern | ours, "
        f"{default_threads} threads | ours, 1 thread | dtw-python loop | speed-up "
        f"({default_threads} thr) | speed-up (1 thr) | A-RMSE ours | A-RMSE reference |",
        "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for step, ours, ours1, ref, v_ours, v_ref, *_ in rows:
        lines.append(
            f"| {step} | {ours * 1e3:.2f} ms | {ours1 * 1e3:.2f} ms | {ref * 1e3:.1f} ms "
            f"| {ref / ours:.1f}x | {ref / ours1:.1f}x | {v_ours:.9f} | {v_ref:.9f} |"
        )
    worst = min(r[3] / r[1] for r in rows)
    lines += [
        "",
        "Fastest single runs (less sensitive to background load): "
        + "; ".join(
            f"{r[0]}: ours {r[7] * 1e3:.2f} ms ({default_threads} thr) / {r[8] * 1e3:.2f} ms "
            f"(1 thr), reference {r[9] * 1e3:.1f} ms, i.e. {r[9] / r[7]:.1f}x / {r[9] / r[8]:.1f}x"
            for r in rows
        )
        + ".",
        "",
        f"- numba threads: {default_threads} by default (NUMBA_NUM_THREADS="
        f"{numba.config.NUMBA_NUM_THREADS}, threading layer {numba.threading_layer()}); "
        "the 1-thread column uses `numba.set_num_threads(1)`. When other processes keep the "
        "CPUs busy, the threaded run can be slower than one thread (each call waits for the "
        "worker thread to get a time slice); `numba.set_num_threads(1)` is then the faster "
        "setting.",
        f"- numba compilation: {compile_cold:.2f} s cold (fresh process, empty cache); "
        f"first call in this process {first_call:.2f} s (on-disk cache load).",
        f"- target >= {TARGET:.0f}x with default threads: "
        f"{'met' if worst >= TARGET else 'NOT met'} (worst {worst:.1f}x); "
        f"values agree to {max(r[6] for r in rows):.1e} relative.",
        f"- machine: {machine}; load average (1 min) {load_before[0]:.2f} before, "
        f"{load_after[0]:.2f} after (other processes share these CPUs, so timings vary "
        "from run to run, the 2-thread column most).",
        f"- command: `.venv/bin/python benchmarks/dtw_speed.py`; "
        f"date: {_dt.date.today().isoformat()}.",
    ]
    section = "\n".join(lines)
    print(section)
    write_section("dtw_speed", section)
    print("\nwrote docs/BENCHMARKS.md")


if __name__ == "__main__":
    main()
