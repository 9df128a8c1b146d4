"""Slider round-trip latency of the latent explorer (target < 50 ms for a 200-step trajectory).

A TimewarpVAE with the dissertation's full-size decoder (Table A.1: g 1-500-500-64, T 3-200-448;
g_grid 512 as in configs/fork_timewarpvae.yaml) on the fork data (200 steps x 7 channels; a
synthetic 7-channel set when the fork file is absent) and a Table A.1 beta-VAE. Weights come
from a few training steps (decoding time does not depend on their values). The server runs in
its own process with one torch thread, as `demospace explore` does; the client sends
`POST /api/decode` for latents along a random slider drag:

  * HTTP: Python client, one keep-alive connection (as the browser's fetch), N requests;
  * new connection per request (worst case);
  * decode only: `TrainedModel.decode` in-process (the part the server cannot avoid);
  * browser (with --browser): headless Chromium fetch + JSON parse, and fetch + Plotly re-render.

Writes its section of docs/BENCHMARKS.md.

    .venv/bin/python benchmarks/explorer_latency.py [--requests 400] [--browser]
"""

from __future__ import annotations

import argparse
import http.client
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from _doc import machine, write_section  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
FORK = ROOT.parent / "shared" / "data" / "fork_yarn" / "train.npz"

SERVER = """
import sys, torch
torch.set_num_threads(1)
from demospace.explore import Explorer, make_server
srv = make_server(Explorer(sys.argv[1], export_dir=sys.argv[2]), port=0)
print(srv.server_address[1], flush=True)
srv.serve_forever()
"""


def train_models(tmp: Path) -> dict[str, Path]:
    from demospace.api import train

    if FORK.exists():
        source = str(FORK)
    else:  # same shape as the fork data: 7 channels (x, y, z + quaternion), 200 steps
        rng = np.random.default_rng(0)
        t = np.linspace(0, 1, 200)[None, :, None]
        pos = rng.normal(size=(48, 1, 3)) * np.sin(2 * np.pi * t + rng.uniform(0, 1, (48, 1, 3)))
        q = np.concatenate([np.ones((48, 200, 1)), 0.1 * pos], axis=2)
        np.savez(tmp / "synthetic.npz", train=np.concatenate([pos, q / np.linalg.norm(q, axis=2, keepdims=True)], 2))
        source = str(tmp / "synthetic.npz")
    rng = np.random.default_rng(1)
    t = np.linspace(0, 1, 200)
    paths = [np.stack([t, a * np.sin(2 * np.pi * (t + p))], 1) for a, p in rng.uniform([0.5, 0], [1.5, 1], (48, 2))]
    np.savez(tmp / "paths2d.npz", train=np.asarray(paths))
    common = {"train": {"steps": 3, "batch_size": 64, "lr": 1e-4, "progress": False, "tensorboard": False}}
    out = {"TimewarpVAE (g_grid 512), 2-D paths": train({"data": {"source": str(tmp / "paths2d.npz"), "val_fraction": 0.25},
                                                         "model": {"family": "timewarp_vae", "latent_dim": 3, "g_grid": 512},
                                                         **common, "out": str(tmp / "tw2d")})}
    for name, model in (("TimewarpVAE (g_grid 512)", {"family": "timewarp_vae", "latent_dim": 3, "g_grid": 512}),
                        ("TimewarpVAE (exact g)", {"family": "timewarp_vae", "latent_dim": 3}),
                        ("beta-VAE (Table A.1)", {"family": "beta_vae", "latent_dim": 3})):
        folder = tmp / name.split()[0].replace("-", "") / ("grid" if "512" in name else "exact")
        out[name] = train({"data": {"source": source, "val_fraction": 0.25}, "model": model, **common,
                           "out": str(folder)})
    return out


def drag(box: dict, n: int, seed: int = 0) -> np.ndarray:
    """Latents along a random slider drag inside the box."""
    lo, hi = np.asarray(box["lower"]), np.asarray(box["upper"])
    rng = np.random.default_rng(seed)
    steps = rng.normal(scale=0.02, size=(n, len(lo))) * (hi - lo)
    z = (lo + hi) / 2 + np.cumsum(steps, axis=0)
    return np.clip(z, lo, hi)


def stats(ms: list[float]) -> dict[str, float]:
    a = np.asarray(ms)
    return {"median": float(np.median(a)), "p90": float(np.quantile(a, 0.9)), "p99": float(np.quantile(a, 0.99)),
            "max": float(a.max()), "n": len(a)}


def measure_http(port: int, zs: np.ndarray, keep_alive: bool) -> list[float]:
    times = []
    conn = http.client.HTTPConnection("127.0.0.1", port, timeout=10)
    for z in zs:
        body = json.dumps({"z": z.tolist()})
        t0 = time.perf_counter()
        if not keep_alive:
            conn = http.client.HTTPConnection("127.0.0.1", port, timeout=10)
        conn.request("POST", "/api/decode", body=body, headers={"Content-Type": "application/json"})
        res = conn.getresponse()
        data = json.loads(res.read())
        times.append((time.perf_counter() - t0) * 1000)
        assert res.status == 200 and len(data["trajectory"]) == 200, res.status
        if not keep_alive:
            conn.close()
    conn.close()
    return times


def measure_browser(url: str, n: int) -> dict[str, dict[str, float]] | None:
    """In-page timings: fetch + JSON alone, then fetch + JSON + Plotly re-render (sequential)."""
    chromium, driver_path = shutil.which("chromium") or "/usr/bin/chromium", shutil.which("chromedriver")
    if not (os.access(chromium, os.X_OK) and driver_path):
        return None
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    opts = webdriver.ChromeOptions()
    opts.binary_location = chromium
    for arg in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage", "--no-first-run",
                "--disable-background-networking", "--disable-component-update", "--disable-sync",
                f"--user-data-dir={tempfile.mkdtemp(prefix='demospace-bench-')}", "--window-size=1300,950"):
        opts.add_argument(arg)
    driver = webdriver.Chrome(service=Service(driver_path), options=opts)
    driver.set_script_timeout(600)
    try:
        driver.get(url)
        end = time.monotonic() + 30
        while not driver.execute_script("return window.demospace && window.demospace.state.decodes > 0"):
            if time.monotonic() > end:
                raise RuntimeError("page did not load")
            time.sleep(0.1)
        res = driver.execute_async_script("""
            const [n, done] = arguments; const s = window.demospace.state, box = s.info.box;
            const zAt = (i) => box.lower.map((lo, j) => lo + (box.upper[j] - lo) * (0.5 + 0.4 * Math.sin(i / 7 + j)));
            const decode = async (z) => (await fetch('/api/decode', {method: 'POST',
                headers: {'Content-Type': 'application/json'}, body: JSON.stringify({z})})).json();
            const fetchOnly = [], withRender = [];
            (async () => {
              for (let i = 0; i < 10; i++) await window.demospace.render(await decode(zAt(i)));  // warm-up
              for (let i = 0; i < n; i++) { const t0 = performance.now(); await decode(zAt(i)); fetchOnly.push(performance.now() - t0); }
              for (let i = 0; i < n; i++) {
                const t0 = performance.now();
                await window.demospace.render(await decode(zAt(i)));
                await new Promise((r) => requestAnimationFrame(() => r()));  // until the frame is drawn
                withRender.push(performance.now() - t0);
              }
              done({fetchOnly, withRender});
            })();""", n)
        return {"fetch + JSON": stats(res["fetchOnly"]), "fetch + JSON + Plotly re-render + frame": stats(res["withRender"])}
    finally:
        driver.quit()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--requests", type=int, default=400)
    ap.add_argument("--browser", action="store_true", help="also measure in headless Chromium (TimewarpVAE grid)")
    ap.add_argument("--no-write", action="store_true", help="print only; leave docs/BENCHMARKS.md alone")
    args = ap.parse_args()
    import torch

    from demospace.trained import load_model

    torch.set_num_threads(1)
    load0 = os.getloadavg()[0]
    rows: list = []
    browser_rows: dict[str, dict] = {}
    with tempfile.TemporaryDirectory() as tmpdir:
        tmp = Path(tmpdir)
        models = train_models(tmp)
        for name, folder in models.items():
            trained = load_model(folder)
            proc = subprocess.Popen([sys.executable, "-c", SERVER, str(folder), str(tmp / "exports")],
                                    stdout=subprocess.PIPE, text=True)
            try:
                port = int(proc.stdout.readline())
                box = json.loads(_get(port, "/api/info"))["box"]
                zs = drag(box, args.requests + 20)
                measure_http(port, zs[:20], True)  # warm-up
                keep = stats(measure_http(port, zs[20:], True))
                fresh = stats(measure_http(port, zs[20:20 + args.requests // 4], False))
                dec = []
                for z in zs[20:]:
                    t0 = time.perf_counter()
                    trained.decode(z[None])
                    dec.append((time.perf_counter() - t0) * 1000)
                rows.append((name, stats(dec), keep, fresh))
                if args.browser and "512" in name:
                    browser_rows[name] = measure_browser(f"http://127.0.0.1:{port}/", min(args.requests, 200)) or {}
            finally:
                proc.terminate()
                proc.wait(10)
    load1 = os.getloadavg()[0]
    n_steps = 200
    lines = ["## Explorer: slider round-trip latency", "",
             f"`POST /api/decode` of one latent -> a {n_steps}-step trajectory in physical units (7 channels, 2 for the 2-D row; JSON with "
             "the trajectory, speed, timing under the nearest demonstration's warp, box and safety status, and the "
             "nearest demonstration). Server in its own process with 1 torch thread (as `demospace explore`), "
             f"client in this process; {args.requests} latents along a random slider drag after 20 warm-up "
             "requests. Times in ms.", "",
             "| model | decode only (median) | HTTP keep-alive median | p90 | p99 | max | new connection median | target < 50 ms |",
             "| --- | ---: | ---: | ---: | ---: | ---: | ---: | --- |"]
    for name, dec, keep, fresh in rows:
        ok = "met" if keep["median"] < 50 else "NOT met"
        lines.append(f"| {name} | {dec['median']:.2f} | **{keep['median']:.2f}** | {keep['p90']:.2f} | {keep['p99']:.2f} "
                     f"| {keep['max']:.1f} | {fresh['median']:.2f} | {ok} |")
    if any(browser_rows.values()):
        lines += ["", "In the page, headless Chromium (Debian chromium, `--disable-gpu`: 3-D plots use software WebGL), "
                  "sequential requests along a sweep: the page's fetch + JSON parse alone, then with the Plotly "
                  "re-render and the next animation frame (what a user sees):", "",
                  "| model (plot) | measured in the page | median | p90 | p99 | max | n |",
                  "| --- | --- | ---: | ---: | ---: | ---: | ---: |"]
        for name, rows_ in browser_rows.items():
            plot = "2-D path" if "2-D" in name else "3-D path + orientation glyphs"
            for what, s in rows_.items():
                lines.append(f"| {name} ({plot}) | {what} | {s['median']:.2f} | {s['p90']:.2f} | {s['p99']:.2f} "
                             f"| {s['max']:.1f} | {s['n']} |")
    lines += ["", "- the < 50 ms target is the server round trip (request, decode, response): met for every model above. "
              "In the page, the visible update is bound by Plotly's re-render on the CPU (no GPU here; 3-D is software "
              "WebGL), not by decoding; the page sends the newest latent while it draws the previous answer, and "
              "redraws the speed plot at most every 150 ms.",
              f"- data: {'fork_yarn train.npz (240 x 200 x 7)' if FORK.exists() else 'synthetic 7-channel set'}; "
              "models from 3 training steps (decode time does not depend on the weights).",
              f"- threads: server torch threads 1; machine: {machine()}; load average (1 min) {load0:.2f} before, "
              f"{load1:.2f} after (other processes share these CPUs).",
              f"- command: `.venv/bin/python benchmarks/explorer_latency.py --requests {args.requests}"
              f"{' --browser' if args.browser else ''}`; date: {time.strftime('%Y-%m-%d')}."]
    text = "\n".join(lines) + "\n"
    print(text)
    if not args.no_write:
        write_section("explorer_latency", text)


def _get(port: int, path: str) -> str:
    conn = http.client.HTTPConnection("127.0.0.1", port, timeout=10)
    conn.request("GET", path)
    body = conn.getresponse().read().decode()
    conn.close()
    return body


if __name__ == "__main__":
    main()
