"""The explorer in a real headless Chromium (Debian's chromium + chromium-driver, via Selenium):
move a slider and check the plot shows the decoder's output, export, drive the latents with an
emulated gamepad. Saves a screenshot to test-artifacts/ (or $DEMOSPACE_TEST_ARTIFACTS).

Chromium is installed by scripts/install_browser.sh (called by `make test`); the test skips,
saying why, only when no chromium/chromedriver can be found.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from conftest import FORK, REPO, wavy

from demospace.api import train
from demospace.explore import Explorer, make_server, start_in_thread
from demospace.trained import load_model

webdriver = pytest.importorskip("selenium.webdriver", reason="selenium is not installed (pip install selenium)")
pytest.importorskip("plotly")
from selenium.webdriver.chrome.service import Service  # noqa: E402
from selenium.webdriver.common.by import By  # noqa: E402
from selenium.webdriver.common.keys import Keys  # noqa: E402

pytestmark = pytest.mark.slow  # a real Chromium per test

SMALL = {"g_hidden": [32, 32], "t_hidden": [16], "m": 8, "k": 10, "enc_channels": [8, 8, 8, 8],
         "temporal_channels": [8, 8, 8, 8, 8, 8]}
ARTIFACTS = Path(os.environ.get("DEMOSPACE_TEST_ARTIFACTS", REPO / "test-artifacts"))
CHROME_ARGS = ["--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
               "--disable-background-networking", "--disable-component-update", "--disable-sync",
               "--no-first-run", "--window-size=1300,950",
               "--enable-unsafe-swiftshader"]  # software WebGL for the 3-D pose plot (our own local page)


def _find(*names: str) -> str | None:
    for n in names:
        path = n if os.path.isabs(n) else shutil.which(n)
        if path and os.access(path, os.X_OK):
            return path
    return None


CHROMIUM = _find("/usr/bin/chromium", "chromium", "chromium-browser", "google-chrome")
DRIVER = _find("/usr/bin/chromedriver", "chromedriver")


@pytest.fixture(scope="module")
def model(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("browser_model")
    np.savez(root / "wavy.npz", train=wavy().values)
    return train({"data": {"source": str(root / "wavy.npz"), "val_fraction": 0.25},
                  "model": {"family": "timewarp_vae", "latent_dim": 2, **SMALL},
                  "train": {"steps": 10, "batch_size": 8, "lr": 1e-3, "progress": False, "tensorboard": False},
                  "out": str(root / "tw")})


@pytest.fixture(scope="module")
def browser(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Any, Path]]:
    if CHROMIUM is None or DRIVER is None:
        pytest.skip("no chromium/chromedriver found (run scripts/install_browser.sh, or apt-get install chromium "
                    "chromium-driver)")
    downloads = tmp_path_factory.mktemp("downloads")
    opts = webdriver.ChromeOptions()
    opts.binary_location = CHROMIUM
    for arg in CHROME_ARGS:
        opts.add_argument(arg)
    profile = tempfile.mkdtemp(prefix="demospace-chromium-")
    opts.add_argument(f"--user-data-dir={profile}")
    opts.add_experimental_option("prefs", {"download.default_directory": str(downloads),
                                           "download.prompt_for_download": False,
                                           "profile.default_content_setting_values.automatic_downloads": 1})
    driver = webdriver.Chrome(service=Service(DRIVER), options=opts)
    driver.set_script_timeout(20)
    try:
        yield driver, downloads
    finally:
        driver.quit()
        shutil.rmtree(profile, ignore_errors=True)


def wait_for(check: Callable[[], Any], what: str, timeout: float = 15.0) -> Any:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        value = check()
        if value:
            return value
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for {what}")


def settled(driver) -> bool:
    """No decode in flight or pending and the plot shows the current latent."""
    return driver.execute_script(
        "const s = window.demospace.state; return !s.inFlight && !s.pending && s.last !== null && "
        "s.last.z.every((v, j) => Math.abs(v - s.z[j]) < 1e-9);")


def plot_xy(driver) -> tuple[np.ndarray, np.ndarray]:
    x, y = driver.execute_script("const d = document.getElementById('plot').data[0]; return [d.x, d.y];")
    return np.asarray(x, dtype=float), np.asarray(y, dtype=float)


def test_explorer_in_headless_chromium(browser, model: Path, tmp_path: Path) -> None:
    driver, downloads = browser
    trained = load_model(model)
    exports = tmp_path / "exports"
    srv = make_server(Explorer(model, export_dir=exports), port=0)
    start_in_thread(srv)
    try:
        driver.get(srv.url)
        wait_for(lambda: driver.execute_script("return window.demospace && window.demospace.state.decodes > 0"),
                 "the first decode")
        info = driver.execute_script("return window.demospace.state.info")
        lo, hi = np.asarray(info["box"]["lower"]), np.asarray(info["box"]["upper"])
        x0, y0 = plot_xy(driver)
        assert len(x0) == trained.n_steps
        # everything came from our server (works offline: no CDN)
        urls = driver.execute_script("return performance.getEntriesByType('resource').map(e => e.name)")
        assert urls and all(u.startswith(srv.url) for u in urls), urls

        # 1. move slider z1 with the keyboard, as a user would
        slider = driver.find_element(By.ID, "z0")
        slider.click()
        slider.send_keys(*([Keys.ARROW_RIGHT] * 80))
        wait_for(lambda: settled(driver), "the plot to catch up with the slider")
        z = np.asarray(driver.execute_script("return window.demospace.state.z"), dtype=float)
        assert float(slider.get_attribute("value")) == pytest.approx(z[0])
        assert z[0] > info["centre"][0] and lo[0] <= z[0] <= hi[0]
        x1, y1 = plot_xy(driver)
        want = trained.decode(z[None])[0]
        assert not np.allclose(np.c_[x1, y1], np.c_[x0, y0])  # the plot changed ...
        np.testing.assert_allclose(np.c_[x1, y1], want, atol=1e-6)  # ... to the decoder's output
        ARTIFACTS.mkdir(parents=True, exist_ok=True)
        driver.save_screenshot(str(ARTIFACTS / "explorer.png"))

        # 2. export: the server writes CSV + JSON of this latent, the browser downloads them
        driver.find_element(By.ID, "export").click()
        status = wait_for(lambda: driver.find_element(By.ID, "export-status").text.strip() not in ("", "exporting…")
                          and driver.find_element(By.ID, "export-status").text, "the export")
        assert status.startswith("exported"), status
        files = sorted(exports.glob("*.json"))
        assert len(files) == 1
        doc = json.loads(files[0].read_text())
        assert doc["latent"] == pytest.approx(z.tolist())
        np.testing.assert_allclose(doc["trajectory"], want, atol=1e-9)
        assert (exports / files[0].name.replace(".json", ".csv")).exists()
        got = wait_for(lambda: sorted(p.name for p in downloads.iterdir() if not p.name.endswith(".crdownload"))
                       if len(list(downloads.iterdir())) >= 2 else None, "the browser downloads", 10)
        assert {Path(n).suffix for n in got} == {".csv", ".json"}

        # 3. a gamepad: left stick right moves z1 up (velocity control), z2 stays
        driver.execute_script("""
            window.__pad = {id: 'fake gamepad (test)', index: 0, connected: true, mapping: 'standard',
                            timestamp: 0, axes: [0.0, 0.0, 0.0, 0.0],
                            buttons: Array.from({length: 17}, () => ({pressed: false, touched: false, value: 0}))};
            Object.defineProperty(navigator, 'getGamepads', {configurable: true,
                                  value: () => [window.__pad, null, null, null]});""")
        driver.execute_script("window.demospace.setLatent(window.demospace.state.info.centre.slice())")
        wait_for(lambda: settled(driver), "the centre latent")
        before = np.asarray(driver.execute_script("return window.demospace.state.z"), dtype=float)
        driver.execute_script("window.__pad.axes = [0.1, 0.0, 0.0, 0.0]")  # inside the dead zone
        time.sleep(0.3)
        assert driver.execute_script("return window.demospace.state.z") == pytest.approx(before.tolist())
        driver.execute_script("window.__pad.axes = [0.9, 0.0, 0.0, 0.0]")
        step = 0.05 * (hi[0] - lo[0])
        wait_for(lambda: driver.execute_script("return window.demospace.state.z")[0] > before[0] + step,
                 "the gamepad to move z1")
        driver.execute_script("window.__pad.axes = [0.0, 0.0, 0.0, 0.0]")
        wait_for(lambda: settled(driver), "the plot after the gamepad")
        moved = np.asarray(driver.execute_script("return window.demospace.state.z"), dtype=float)
        assert moved[1] == pytest.approx(before[1]) and moved[0] <= hi[0]
        np.testing.assert_allclose(np.c_[plot_xy(driver)], trained.decode(moved[None])[0], atol=1e-6)
        assert "fake gamepad" in driver.find_element(By.ID, "gamepad-status").text

        # button A snaps to the nearest training demonstration's latent
        nearest = driver.execute_script("return window.demospace.state.last.nearest")
        driver.execute_script("window.__pad.buttons[0] = {pressed: true, touched: true, value: 1}")
        demo_z = np.clip(np.asarray(nearest["latent"]), lo, hi)
        wait_for(lambda: np.allclose(driver.execute_script("return window.demospace.state.z"), demo_z, atol=1e-5),
                 "the snap to the nearest demonstration")
        driver.execute_script("window.__pad.buttons[0] = {pressed: false, touched: false, value: 0}")
        # button B exports
        driver.execute_script("window.__pad.buttons[1] = {pressed: true, touched: true, value: 1}")
        wait_for(lambda: len(list(exports.glob("*.json"))) == 2, "the gamepad export")
        driver.save_screenshot(str(ARTIFACTS / "explorer_gamepad.png"))
    finally:
        srv.shutdown()
        srv.server_close()


def test_pose_model_shows_a_3d_path_with_orientation_glyphs(browser, tmp_path: Path) -> None:
    if not FORK.exists():
        pytest.skip("fork_yarn data not available (../shared/data/fork_yarn/train.npz)")
    driver, _ = browser
    folder = train({"data": {"source": str(FORK), "val_fraction": 0.25},
                    "model": {"family": "timewarp_vae", "latent_dim": 3, "g_grid": 64, **SMALL},
                    "train": {"steps": 5, "batch_size": 16, "lr": 1e-3, "progress": False, "tensorboard": False},
                    "out": str(tmp_path / "fork")})
    trained = load_model(folder)
    srv = make_server(Explorer(folder, export_dir=tmp_path / "exports"), port=0)
    start_in_thread(srv)
    try:
        driver.get(srv.url)
        wait_for(lambda: driver.execute_script("return window.demospace && window.demospace.state.decodes > 0"),
                 "the first decode")
        wait_for(lambda: settled(driver), "the plot")
        info = driver.execute_script("return window.demospace.state.info")
        assert info["kind"] == "pose3d" and info["quaternion_index"] == [3, 4, 5, 6]
        data = driver.execute_script("return document.getElementById('plot').data.map("
                                     "t => ({type: t.type, name: t.name, x: t.x, y: t.y, z: t.z}))")
        z = np.asarray(driver.execute_script("return window.demospace.state.z"), dtype=float)
        want = trained.decode(z[None])[0]
        path = data[0]
        assert path["type"] == "scatter3d"
        np.testing.assert_allclose(np.c_[path["x"], path["y"], path["z"]], want[:, :3], atol=1e-6)
        start = next(t for t in data if t["name"] == "start")
        np.testing.assert_allclose([start["x"][0], start["y"][0], start["z"][0]], want[0, :3], atol=1e-6)
        glyphs = [t for t in data if t["name"].startswith("tool ")]
        assert len(glyphs) == 6 and any("(start)" in t["name"] for t in glyphs)
        assert "nearest demo" in " ".join(t["name"] for t in data)
        ARTIFACTS.mkdir(parents=True, exist_ok=True)
        driver.save_screenshot(str(ARTIFACTS / "explorer_pose.png"))
    finally:
        srv.shutdown()
        srv.server_close()
