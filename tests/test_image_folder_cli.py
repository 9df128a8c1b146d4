"""`demospace info` and `demospace sample` on an image-model folder (real training, real files)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from PIL import Image
from typer.testing import CliRunner

from demospace.cli import app
from demospace.images.folder import image_grid


@pytest.fixture(scope="module")
def image_model(tmp_path_factory):
    from demospace.images.training import train_image_vae

    out = tmp_path_factory.mktemp("img") / "m"
    return train_image_vae({"latent_dim": 3, "objective": "tcvae", "dataset_size": 64},
                           {"steps": 2, "batch_size": 8, "progress": False, "tensorboard": False},
                           {"source": "images:three_dots", "options": {"n_images": 64}, "val_fraction": 0.25}, out)


def test_info_on_image_folder(image_model) -> None:
    runner = CliRunner()
    res = runner.invoke(app, ["info", str(image_model)])
    assert res.exit_code == 0, res.output
    assert "image_vae (objective tcvae)  latent_dim=3" in res.output and "1x64x64" in res.output
    assert "KL nats" in res.output and "training: 2 steps, finished" in res.output
    res = runner.invoke(app, ["info", str(image_model), "--json"])
    facts = json.loads(res.output)
    assert facts["kind"] == "image" and facts["image_shape"] == [1, 64, 64] and facts["latent_dim"] == 3
    assert set(facts["metrics"]["splits"]) == {"train", "val"}


def test_sample_images_png_and_npz(image_model, tmp_path) -> None:
    runner = CliRunner()
    png = tmp_path / "grid.png"
    res = runner.invoke(app, ["sample", str(image_model), "--z", "0,0,0", "--random", "4", "--out", str(png)])
    assert res.exit_code == 0, res.output
    assert "wrote 5 images (1x64x64)" in res.output
    with Image.open(png) as im:  # 5 tiles in one row, 2-pixel padding
        assert im.size == (5 * 66 + 2, 66 + 2) and im.mode == "L"
    npz = tmp_path / "s.npz"
    res = runner.invoke(app, ["sample", str(image_model), "--random", "3", "--seed", "1", "--out", str(npz)])
    assert res.exit_code == 0, res.output
    with np.load(npz) as f:
        assert f["images"].shape == (3, 1, 64, 64) and f["z"].shape == (3, 3)
        assert 0.0 <= f["images"].min() and f["images"].max() <= 1.0
        z = f["z"]
    np.testing.assert_allclose(z, np.random.default_rng(1).standard_normal((3, 3)), rtol=1e-6)


def test_sample_image_errors_are_one_line(image_model, tmp_path) -> None:
    runner = CliRunner()
    res = runner.invoke(app, ["sample", str(image_model), "--out", str(tmp_path / "x.csv")])
    assert res.exit_code == 2 and ".png grid or an .npz" in res.output and "Traceback" not in res.output
    res = runner.invoke(app, ["sample", str(image_model), "--z", "1,2", "--out", str(tmp_path / "x.png")])
    assert res.exit_code == 2 and "3 latent dimensions" in res.output


def test_image_grid_layout() -> None:
    imgs = np.zeros((3, 3, 4, 4), dtype=np.float32)
    imgs[1] = 1.0
    grid = image_grid(imgs, columns=2, pad=1)
    assert grid.shape == (2 * 5 + 1, 2 * 5 + 1, 3) and grid.dtype == np.uint8
    assert (grid[1:5, 1:5] == 0).all() and (grid[1:5, 6:10] == 255).all() and (grid[0] == 255).all()
