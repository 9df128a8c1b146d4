"""ImageVAE (Tables A.2 / A.3), image training through the shared trainer, and the trainer's
hooks for it: independent batches and an auxiliary optimiser, both resumed exactly."""

from __future__ import annotations

import json
import sys
import types
from collections.abc import Mapping
from dataclasses import dataclass

import pytest
import torch
from torch import nn

from demospace.api import train
from demospace.errors import ConfigError
from demospace.images.training import load_image_model, train_image_vae
from demospace.models import build_model
from demospace.models.base import LatentModel, ModelConfig
from demospace.nn.image import ImageDecoder, ImageEncoder
from demospace.training.checkpoint import load_tensors
from demospace.training.trainer import TrainConfig, Trainer, independent_batch_indices

QUIET = {"progress": False, "tensorboard": False}


def test_architectures_follow_tables_a2_a3() -> None:
    enc, dec = ImageEncoder(64, 3, 10), ImageDecoder(64, 3, 10)
    convs = [m for m in enc.trunk if isinstance(m, nn.Conv2d)]
    assert [c.out_channels for c in convs] == [32, 32, 64, 64] and all(c.kernel_size == (4, 4) for c in convs)
    deconvs = [m for m in dec.deconv if isinstance(m, nn.ConvTranspose2d)]
    assert [c.out_channels for c in deconvs] == [64, 32, 32, 3]
    mu, logvar = enc(torch.rand(2, 3, 64, 64))
    assert mu.shape == logvar.shape == (2, 10) and dec(mu).shape == (2, 3, 64, 64)
    enc16, dec16 = ImageEncoder(16, 1, 10), ImageDecoder(16, 1, 10)
    assert [c.out_channels for c in enc16.trunk if isinstance(c, nn.Conv2d)] == [64, 128]
    last = [m for m in dec16.deconv if isinstance(m, nn.ConvTranspose2d)][-1]
    assert last.stride == (1, 1) and last.kernel_size == (3, 3)
    assert dec16(enc16(torch.rand(2, 1, 16, 16))[0]).shape == (2, 1, 16, 16)



def test_logvar_head_starts_at_the_references_posterior_width() -> None:
    """The reference lowers the log-variance bias by 3 (sigma ~ 0.22 at the start); 0 keeps PyTorch's
    default (sigma ~ 1); the shift draws no random numbers, so every weight is otherwise identical."""
    x = torch.rand(64, 1, 64, 64)
    sigmas, states = {}, {}
    for bias in (-3.0, 0.0):
        torch.manual_seed(0)
        m = build_model("image_vae", {"logvar_bias": bias})
        _, logvar = m.encoder(x)
        sigmas[bias] = float(logvar.mul(0.5).exp().median())
        states[bias] = m.state_dict()
    assert sigmas[-3.0] == pytest.approx(0.22, abs=0.03) and sigmas[0.0] == pytest.approx(1.0, abs=0.1)
    assert build_model("image_vae", {}).config.logvar_bias == -3.0
    for key, value in states[0.0].items():
        expected = value - 3.0 if key == "encoder.logvar.bias" else value
        assert torch.allclose(states[-3.0][key], expected), key

def test_config_errors_name_the_key() -> None:
    with pytest.raises(ConfigError, match="model.image_size"):
        build_model("image_vae", {"image_size": 32})
    with pytest.raises(ConfigError, match="model.jacobian_columns"):
        build_model("image_vae", {"jacobian_columns": 2})
    with pytest.raises(ConfigError, match="model.jacobian"):
        build_model("image_vae", {"jacobian": "exact"})


def test_loss_terms_and_annealed_gamma() -> None:
    torch.manual_seed(0)
    m = build_model("image_vae", {"image_size": 16, "jacobian_gamma": 0.5, "jacobian": "sampled",
                                  "jacobian_columns": 2})
    x = torch.rand(4, 1, 16, 16)
    t = m.loss({"x": x})
    assert set(t) == {"loss", "recon", "kl", "jacobian"}
    assert torch.allclose(t["loss"], t["recon"] + 4.0 * t["kl"] + 0.5 * t["jacobian"])
    off = m.loss({"x": x}, {"jacobian_gamma": 0.0, "beta": 1.0})
    assert "jacobian" not in off and torch.allclose(off["loss"], off["recon"] + off["kl"])


@pytest.mark.slow
def test_short_training_lowers_the_loss_and_round_trips(tmp_path) -> None:
    folder = train_image_vae({"latent_dim": 4, "jacobian_gamma": 0.01, "jacobian": "sampled", "jacobian_detach": False},
                             {"steps": 40, "batch_size": 16, "lr": 1e-3, "sampling": "independent",
                              "anneal": {"jacobian_gamma": 20}, "checkpoint_every": 20, **QUIET},
                             {"source": "images:three_dots", "options": {"n_images": 400}, "val_fraction": 0.1},
                             tmp_path / "m")
    log = [json.loads(line) for line in (folder / "log.jsonl").read_text().splitlines()]
    first, last = sum(r["recon"] for r in log[:5]) / 5, sum(r["recon"] for r in log[-5:]) / 5
    assert last < 0.8 * first
    assert log[-1]["w_jacobian_gamma"] == pytest.approx(0.01) and "jacobian" in log[-1]
    metrics = json.loads((folder / "metrics.json").read_text())
    assert metrics["kind"] == "image" and set(metrics["splits"]) == {"train", "val"}
    assert metrics["splits"]["val"]["n"] == 40
    model = load_image_model(folder)
    weights = load_tensors(folder / "weights.safetensors")
    assert all(torch.equal(v, weights[k]) for k, v in model.state_dict().items())
    x = torch.rand(2, 1, 64, 64)
    assert model.decode(model.encode(x)[0]).shape == (2, 1, 64, 64)
    cfg = json.loads((folder / "config.json").read_text())
    assert cfg["kind"] == "image" and cfg["data"]["image_set"] == "three_dots" and cfg["model"]["image_size"] == 64


def test_train_config_dispatches_image_sources(tmp_path) -> None:
    cfg = {"data": {"source": "images:three_dots", "options": {"n_images": 64}, "val_fraction": 0},
           "model": {"family": "image_vae", "latent_dim": 2, "image_size": 16},
           "train": {"steps": 2, "batch_size": 8, **QUIET}, "out": str(tmp_path / "m")}
    with pytest.raises(ConfigError, match="model.image_size: 16, but three_dots images have size 64"):
        train(cfg)
    cfg["model"].pop("image_size")
    folder = train(cfg)
    assert json.loads((folder / "metrics.json").read_text())["training"]["status"] == "finished"
    cfg["model"]["family"] = "beta_vae"
    with pytest.raises(ConfigError, match="image sets need image_vae"):
        train(cfg, out=tmp_path / "other")


def test_independent_batches_are_a_function_of_seed_and_step() -> None:
    a = independent_batch_indices(5, 1000, 64, seed=3)
    assert torch.equal(a, independent_batch_indices(5, 1000, 64, seed=3))
    assert not torch.equal(a, independent_batch_indices(6, 1000, 64, seed=3))
    assert not torch.equal(a, independent_batch_indices(5, 1000, 64, seed=4))
    assert a.min() >= 0 and a.max() < 1000


# --- the auxiliary-optimiser hook, on a tiny test-only model ------------------------------------

@dataclass
class TinyConfig(ModelConfig):
    latent_dim: int = 2


class TinyAux(LatentModel):
    """A linear autoencoder with a 'critic' trained by its own optimiser on the codes."""

    family = "tiny_aux"
    config_class = TinyConfig

    def __init__(self, config: TinyConfig) -> None:
        super().__init__(config)
        self.enc, self.dec, self.critic = nn.Linear(6, 2), nn.Linear(2, 6), nn.Linear(2, 1)

    def encode(self, x):
        return self.enc(x), None

    def decode(self, z, t=None):
        return self.dec(z)

    def loss(self, batch: Mapping[str, torch.Tensor], weights=None):
        z = self.enc(batch["x"]) + 0.1 * torch.randn(len(batch["x"]), 2)
        recon = (self.dec(z) - batch["x"]).pow(2).mean()
        adv = self.critic(z.detach()).mean()  # the main loss also reaches the critic: the hook must ignore that
        return {"loss": recon + 0.1 * adv, "recon": recon}

    def auxiliary_optimizer(self):
        return list(self.critic.parameters()), {"lr": 5e-2, "betas": (0.5, 0.9)}

    def auxiliary_loss(self, batch):
        with torch.no_grad():
            z = self.enc(batch["x"])
        return {"loss": (self.critic(z) - 1.0).pow(2).mean(), "critic": self.critic(z).mean()}


def _fit(folder, steps: int, resume: bool = False) -> TinyAux:
    folder.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(0)
    model = TinyAux(TinyConfig())
    x = torch.randn(40, 6, generator=torch.Generator().manual_seed(1))
    cfg = TrainConfig(steps=steps, batch_size=8, lr=1e-2, checkpoint_every=3, sampling="independent", **QUIET)
    trainer = Trainer(model, x, cfg, folder)
    assert {id(p) for g in trainer.opt.param_groups for p in g["params"]}.isdisjoint(
        {id(p) for p in model.critic.parameters()})
    trainer.fit(resume=resume)
    return model


def test_auxiliary_optimizer_steps_and_resumes_exactly(tmp_path) -> None:
    full = _fit(tmp_path / "full", 8)
    log = [json.loads(line) for line in (tmp_path / "full" / "log.jsonl").read_text().splitlines()]
    assert "aux_loss" in log[-1] and "aux_critic" in log[-1]
    assert log[-1]["aux_loss"] < log[0]["aux_loss"]  # the critic learns its own target
    _fit(tmp_path / "part", 6)  # last checkpoint at step 6 ...
    resumed = _fit(tmp_path / "part", 8, resume=True)  # ... continued to 8
    for (k, a), b in zip(full.state_dict().items(), resumed.state_dict().values(), strict=True):
        assert torch.equal(a, b), k
    state = json.loads((tmp_path / "part" / "checkpoint" / "state.json").read_text())
    assert "aux_optimizer" in state
    assert any(k.startswith("aux.") for k in load_tensors(tmp_path / "part" / "checkpoint" / "optimizer.safetensors"))


def test_objective_contract_with_the_disentangle_module(tmp_path, monkeypatch) -> None:
    """The ImageVAE side of the #9 contract, against a stand-in for demospace.models.disentangle."""
    fake = types.ModuleType("demospace.models.disentangle")
    calls = {}

    def regularizer_terms(model, *, mu, logvar, z, weights):
        calls["reg"] = weights
        kl = 0.5 * (mu.pow(2) + logvar.exp() - 1 - logvar).sum(1).mean()
        return {"reg": 2.0 * kl, "kl_reg": kl}

    fake.regularizer_terms = regularizer_terms
    fake.build_discriminator = lambda d: nn.Sequential(nn.Linear(d, 8), nn.ReLU(), nn.Linear(8, 2))

    def discriminator_loss(disc, z):
        logits = disc(z)
        return {"loss": logits.logsumexp(1).mean() - logits[:, 0].mean(), "acc": (logits.argmax(1) == 0).float().mean()}

    fake.discriminator_loss = discriminator_loss
    fake.discriminator_adam_kwargs = lambda cfg: {"lr": cfg.discriminator_lr, "betas": (0.5, 0.9)}
    monkeypatch.setitem(sys.modules, "demospace.models.disentangle", fake)
    m = build_model("image_vae", {"image_size": 16, "objective": "dip_i"})
    t = m.loss({"x": torch.rand(4, 1, 16, 16)}, {"beta": 1.0})
    assert torch.allclose(t["loss"], t["recon"] + t["reg"]) and "kl_reg" in t and calls["reg"] == {"beta": 1.0}
    assert m.auxiliary_optimizer() is None
    folder = train_image_vae({"image_size": 16, "latent_dim": 3, "objective": "factor"},
                             {"steps": 3, "batch_size": 4, **QUIET},
                             {"source": "images:patches", "options": {"n_patches": 16, "images": ["camera"]},
                              "val_fraction": 0}, tmp_path / "factor") if _has_skimage() else None
    if folder is not None:
        last = json.loads((folder / "log.jsonl").read_text().splitlines()[-1])
        assert "aux_loss" in last and "aux_acc" in last
        assert any(k.startswith("discriminator.") for k in load_tensors(folder / "weights.safetensors"))
        assert load_image_model(folder).discriminator is not None


def _has_skimage() -> bool:
    try:
        import skimage  # noqa: F401
    except ImportError:
        return False
    return True


def test_folders_written_before_the_jacobian_rename_still_load(tmp_path) -> None:
    """Image models used to call the Jacobian weight `gamma` and its epsilon `fd_eps`."""
    folder = train_image_vae({"latent_dim": 3, "jacobian_gamma": 0.05, "jacobian_eps": 0.002},
                             {"steps": 2, "batch_size": 8, **QUIET},
                             {"source": "images:three_dots", "options": {"n_images": 32}}, tmp_path / "m")
    new = load_image_model(folder)
    cfg = json.loads((folder / "config.json").read_text())
    model_cfg = cfg["model"]
    model_cfg["gamma"], model_cfg["fd_eps"] = model_cfg.pop("jacobian_gamma"), model_cfg.pop("jacobian_eps")
    (folder / "config.json").write_text(json.dumps(cfg))
    old = load_image_model(folder)
    assert old.config.jacobian_gamma == 0.05 and old.config.jacobian_eps == 0.002
    z = torch.randn(4, 3)
    assert torch.equal(old.decode(z), new.decode(z))


def _fit_image_vae(folder, steps: int, resume: bool = False) -> torch.nn.Module:
    folder.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(0)
    model = build_model("image_vae", {"latent_dim": 4})
    x = (torch.rand(12, 1, 64, 64, generator=torch.Generator().manual_seed(1)) > 0.8).float()
    cfg = TrainConfig(steps=steps, batch_size=4, lr=1e-3, checkpoint_every=3, sampling="independent", **QUIET)
    Trainer(model, x, cfg, folder).fit(resume=resume)
    return model


def test_an_image_vae_run_resumes_exactly_with_channels_last_weights(tmp_path) -> None:
    """Adam's moments are saved contiguous but the conv weights are channels-last; the resumed
    optimiser must hold them in the weights' layout, or the fused Adam pairs the wrong elements."""
    full = _fit_image_vae(tmp_path / "full", 6)
    _fit_image_vae(tmp_path / "part", 3)
    resumed = _fit_image_vae(tmp_path / "part", 6, resume=True)
    conv = resumed.encoder.trunk[2].weight
    assert conv.is_contiguous(memory_format=torch.channels_last) and not conv.is_contiguous()
    for (k, a), b in zip(full.state_dict().items(), resumed.state_dict().values(), strict=True):
        assert torch.equal(a, b), k
