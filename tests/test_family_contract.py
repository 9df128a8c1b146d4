"""Every registered model family against the `LatentModel` interface, with no per-family code:
build, encode / decode shapes, a model-folder round trip through the training pipeline, and
declared capabilities true to behaviour. A new family in `models.REGISTRY` is checked here."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import wavy

from demospace.api import train
from demospace.images import load_image_model
from demospace.models import families, model_class
from demospace.models.base import LatentModel, grid, grid_at_times
from demospace.trained import load_model
from demospace.training import checkpoint as ckpt

N_STEPS, B = 200, 5
#: image families train on a small three-dots set
IMAGE_DATA = {"source": "images:three_dots", "options": {"n_images": 64}, "val_fraction": 0.25}


def _data(kind: str, root: Path) -> dict:
    if kind == "image":
        return IMAGE_DATA
    path = root / "wavy.npz"
    if not path.exists():
        np.savez(path, train=wavy(16, steps=N_STEPS).values)
    return {"source": str(path), "n_steps": N_STEPS, "val_fraction": 0.25}


@pytest.fixture(scope="module")
def folders(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """One short training run per family, through the one pipeline (`demospace.api.train`)."""
    root = tmp_path_factory.mktemp("contract")
    out = {}
    for family in families():
        kind = model_class(family).data_kind
        out[family] = train({"data": _data(kind, root), "model": {"family": family, "latent_dim": 2},
                             "train": {"steps": 3, "batch_size": 4, "progress": False, "tensorboard": False,
                                       "eval_every": 0},
                             "out": str(root / family)})
    return out


def _load(family: str, folder: Path) -> tuple[LatentModel, torch.Tensor]:
    """The folder's model and a batch of its own kind of data (normalised)."""
    if model_class(family).data_kind == "image":
        model = load_image_model(folder)
        return model, torch.rand(B, *model.image_shape)
    trained = load_model(folder)
    return trained.model, trained.normalize(wavy(B, steps=N_STEPS, seed=3))


@pytest.mark.parametrize("family", families())
def test_family_builds_encodes_and_decodes_with_the_interface_shapes(family: str, folders: dict[str, Path]) -> None:
    model, x = _load(family, folders[family])
    assert model.family == family and isinstance(model.config, model.config_class)
    assert model.data_kind in ("trajectory", "image")
    mu, logvar = model.encode(x)
    assert mu.shape == (B, 2) and torch.isfinite(mu).all()
    assert logvar is None or logvar.shape == (B, 2)
    y = model.decode(mu)
    if model.data_kind == "image":
        assert y.shape == x.shape and ((y >= 0) & (y <= 1)).all()
        return
    assert y.shape == x.shape and torch.isfinite(y).all()
    t = torch.linspace(0, 1, 13) ** 1.5
    assert model.decode(mu, t).shape == (B, 13, x.shape[2])
    assert torch.allclose(model.decode(mu, grid(N_STEPS)), y, atol=1e-5)


@pytest.mark.parametrize("family", families())
def test_declared_capabilities_are_true_to_behaviour(family: str, folders: dict[str, Path]) -> None:
    model, x = _load(family, folders[family])
    mu = model.encode(x)[0].detach()
    if model.data_kind == "trajectory":
        t = torch.rand(11)
        if not model.decodes_any_time:  # a grid decoder is its grid output, interpolated
            assert torch.allclose(model.decode(mu, t), grid_at_times(model.decode(mu), t), atol=1e-5)
        else:  # the decoder itself at each time: one time alone gives that time's row
            alone = torch.cat([model.decode(mu, t[k:k + 1]) for k in range(len(t))], dim=1)
            assert torch.allclose(alone, model.decode(mu, t), atol=1e-5)
    z = mu.clone().requires_grad_(True)
    if model.torch_decoder:
        model.decode(z).sum().backward()
        assert z.grad is not None and torch.isfinite(z.grad).all()
    else:
        assert not model.decode(z).requires_grad
    if model.has_warper:
        assert model.reconstruct_warped(x).shape == x.shape
    else:
        with pytest.raises(NotImplementedError):
            model.reconstruct_warped(x)
    if model.has_timing:
        theta = model.timing(x)
        assert theta.shape[0] == B and model.decode_warped(mu, theta).shape == x.shape
    else:
        with pytest.raises(NotImplementedError):
            model.timing(x)
    aux = model.auxiliary_optimizer()
    if aux is not None:
        params, kwargs = aux
        ids = {id(p) for p in model.parameters()}
        assert params and all(id(p) in ids for p in params) and isinstance(kwargs, dict)
        assert torch.isfinite(model.auxiliary_loss({"x": x})["loss"])
    if model.trainable:
        assert torch.isfinite(model.loss({"x": x})["loss"])


@pytest.mark.parametrize("family", families())
def test_folder_round_trip_and_the_physical_decoder(family: str, folders: dict[str, Path], tmp_path: Path) -> None:
    """Weights written into a model folder come back exactly (checked on perturbed weights, so a
    reader that ignored the file would fail); for trajectory models `physical_decoder` (search,
    ONNX) equals `TrainedModel.decode` at the grid and at other times."""
    folder = tmp_path / family
    shutil.copytree(folders[family], folder)
    model, _ = _load(family, folder)
    with torch.no_grad():
        for tensor in model.state_dict().values():
            if tensor.is_floating_point():
                tensor.add_(0.01 * torch.randn_like(tensor))
    ckpt.save_tensors(folder / ckpt.WEIGHTS, model.state_dict())
    again, _ = _load(family, folder)
    before, _ = _load(family, folders[family])
    z = torch.randn(B, 2)
    with torch.no_grad():
        assert torch.equal(again.decode(z), model.decode(z))
        assert not torch.equal(before.decode(z), model.decode(z))
    if model.data_kind != "trajectory" or not model.torch_decoder:
        return
    trained = load_model(folder)
    dec = trained.physical_decoder()
    t = np.sort(np.random.default_rng(0).uniform(0, 1, 17)).astype(np.float32)
    with torch.no_grad():
        assert np.allclose(dec(z).numpy(), trained.decode(z.numpy()), atol=1e-4)
        assert np.allclose(dec(z, torch.from_numpy(t)).numpy(), trained.decode(z.numpy(), t), atol=1e-4)
