"""Device-generic code without a GPU (the accelerator issue's tests that run on this CPU machine).

Every family's training step, regularizers (all Jacobian estimators, curvature, warp penalty, the
disentanglement objectives and FactorVAE's discriminator), the timing-noise augmentation, the
gridded g and decoding run on PyTorch's ``meta`` device: a tensor created on the CPU by mistake
meets a meta tensor and raises a device mismatch. Paths with no meta kernel are named where they
are skipped and tested on the CPU instead. Tests that need CUDA carry the ``gpu`` marker and are
skipped (and counted as skipped) without it.
"""

from __future__ import annotations

import json
import multiprocessing
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import wavy
from safetensors.torch import load_file

from demospace.api import train
from demospace.data.augment import timing_noise
from demospace.device import module_device, resolve_device
from demospace.errors import ConfigError
from demospace.images.data import ImageArray
from demospace.models import build_model, families, model_class
from demospace.sweep.backends import LocalBackend, visible_gpus, workers_per_gpu
from demospace.trained import load_model
from demospace.training.run_config import parse_run_config

META = torch.device("meta")
NO_CUDA = not torch.cuda.is_available()

#: (family, extra model options): every trainable family, and every switch that creates tensors
VARIANTS: list[tuple[str, dict]] = [
    ("beta_vae", {}), ("beta_vae", {"jacobian_gamma": 0.1, "jacobian": "fd"}),
    ("beta_vae", {"jacobian_gamma": 0.1, "jacobian": "jvp"}),
    ("beta_vae", {"jacobian_gamma": 0.1, "jacobian": "sampled"}),
    ("timewarp_vae", {}), ("timewarp_vae", {"warper": "identity"}), ("timewarp_vae", {"t_hidden": []}),
    ("timewarp_vae", {"gamma": 0.1}), ("timewarp_vae", {"g_grid": 64}), ("timewarp_vae", {"recon_timesteps": 20}),
    ("timewarp_vae", {"jacobian_gamma": 0.1, "jacobian": "fd"}),
    ("timewarp_vae", {"jacobian_gamma": 0.1, "jacobian": "jvp"}),
    ("timewarp_vae", {"jacobian_gamma": 0.1, "jacobian": "sampled", "jacobian_detach": False}),
    ("rate_invariant_vae", {}),
    ("pose_vae", {}), ("pose_vae", {"gamma": 0.1}),
    ("pose_vae", {"gamma": 0.1, "curv_points": "gaussian", "curv_relative": True}),
    ("curv_vae", {}), ("curv_vae", {"gamma": 0.1, "curv_points": "gaussian", "curv_relative": True}),
    ("image_vae", {}), ("image_vae", {"objective": "annealed"}), ("image_vae", {"objective": "factor"}),
    ("image_vae", {"objective": "dip_i"}), ("image_vae", {"objective": "dip_ii"}),
    ("image_vae", {"objective": "tcvae"}),
    ("image_vae", {"jacobian_gamma": 0.1, "jacobian": "fd"}), ("image_vae", {"jacobian_gamma": 0.1, "jacobian": "jvp"}),
    ("image_vae", {"jacobian_gamma": 0.1, "jacobian": "sampled", "jacobian_detach": False}),
]
# Not on meta: timewarp_vae warper "dtw" (its loss runs the numba DTW on the CPU copy of the batch;
# meta tensors hold no data): test_dtw_loss_moves_the_batch_to_the_cpu_and_back covers it.


def _model_and_batch(family: str, extra: dict) -> tuple[torch.nn.Module, torch.Tensor]:
    torch.manual_seed(0)
    if model_class(family).data_kind == "image":
        return build_model(family, {"latent_dim": 4, **extra}), torch.rand(3, 1, 64, 64)
    d = 7 if family in ("pose_vae", "curv_vae") else 3
    params = {"latent_dim": 2, "n_steps": 64, "n_channels": d, **extra}
    if family == "beta_vae":
        params["dec_fc"] = 256  # the upsampling decoder's size for 64 steps
    return build_model(family, params), torch.randn(3, 64, d)


def test_every_trainable_family_is_covered() -> None:
    covered = {f for f, _ in VARIANTS}
    assert covered == {f for f in families() if model_class(f).trainable}


@pytest.mark.parametrize(("family", "extra"), VARIANTS, ids=[f"{f}-{'-'.join(map(str, e.values())) or 'default'}"
                                                             for f, e in VARIANTS])
def test_training_step_and_decoding_create_every_tensor_on_the_inputs_device(family: str, extra: dict) -> None:
    model, x = _model_and_batch(family, extra)
    model.to(META)
    x = x.to(META)
    if model.data_kind == "trajectory":
        x = timing_noise(x, 0.1)
        assert x.device == META
    terms = model.loss({"x": x})
    assert all(v.device == META for v in terms.values())
    terms["loss"].backward()
    assert all(p.grad is None or p.grad.device == META for p in model.parameters())
    if model.auxiliary_optimizer() is not None:  # FactorVAE's discriminator
        model.auxiliary_loss({"x": x})["loss"].backward()
    mu, _ = model.encode(x)
    assert model.decode(mu).device == META
    if model.data_kind == "trajectory":
        assert model.decode(mu, torch.linspace(0, 1, 7)).device == META  # CPU times follow z
        if model.has_timing:
            assert model.decode_warped(mu, model.timing(x)).device == META


@pytest.mark.parametrize("family", ["pca", "parametric_dmp"])
def test_closed_form_models_decode_on_the_device_of_their_weights(family: str) -> None:
    x = torch.from_numpy(wavy(12, steps=50).values.astype(np.float32))
    model = build_model(family, {"latent_dim": 2, "n_steps": 50, "n_channels": 2})
    model.fit(x)
    mu, _ = model.encode(x)
    if family == "pca":  # a torch decoder: runs on meta like the VAEs
        model.to(META)
        assert model.decode(mu.to(META)).device == META
    else:  # numpy rollouts: the result comes back on the latents' device (CPU here)
        assert model.decode(mu).device == mu.device


def test_dtw_loss_moves_the_batch_to_the_cpu_and_back() -> None:
    model, x = _model_and_batch("timewarp_vae", {"warper": "dtw"})
    terms = model.loss({"x": x})
    terms["loss"].backward()
    assert terms["recon"].device == x.device and torch.isfinite(terms["loss"])


def test_physical_decoder_runs_on_the_models_device(tmp_path: Path) -> None:
    folder = _train_small(tmp_path / "m", "timewarp_vae")
    trained = load_model(folder)
    trained.model.to(META)
    dec = trained.physical_decoder()
    assert dec.scale.device == META and dec(torch.zeros(2, 2, device=META)).device == META
    assert dec(torch.zeros(2, 2, device=META), torch.linspace(0, 1, 9)).shape == (2, 9, 2)


# --- device selection -----------------------------------------------------------------------------

def test_resolve_device_names_and_errors() -> None:
    assert resolve_device("cpu") == torch.device("cpu")
    assert resolve_device("auto") == torch.device("cuda" if torch.cuda.is_available() else "cpu")
    assert resolve_device(" CPU ") == torch.device("cpu")
    with pytest.raises(ConfigError, match=r"train.device: unknown device 'gpu'; use auto"):
        resolve_device("gpu", "train.device")


@pytest.mark.skipif(not NO_CUDA, reason="this machine has CUDA")
@pytest.mark.parametrize("name", ["cuda", "cuda:1"])
def test_a_missing_cuda_device_is_a_one_line_error(name: str) -> None:
    with pytest.raises(ConfigError, match=f"train.device: '{name}' asked for, but torch sees no CUDA GPU") as info:
        resolve_device(name, "train.device")
    assert "\n" not in str(info.value)


def test_a_misspelt_device_is_refused_when_the_config_is_read() -> None:
    with pytest.raises(ConfigError, match=r"train.device: unknown device 'cuda0'"):
        parse_run_config({"data": {"source": "x.npz"}, "model": {"family": "pca"}, "train": {"device": "cuda0"}})


def _config(data: Path, out: Path, family: str = "beta_vae", **train_opts: object) -> dict:
    if not data.exists():
        np.savez(data, train=wavy(12, steps=64).values)
    model = {"family": family, "latent_dim": 2}
    if family == "beta_vae":
        model["dec_fc"] = 256
    return {"data": {"source": str(data), "n_steps": 64, "val_fraction": 0.25}, "model": model,
            "train": {"steps": 6, "batch_size": 4, "progress": False, "tensorboard": False, "checkpoint_every": 3,
                      **train_opts},
            "out": str(out)}


def _train_small(out: Path, family: str = "beta_vae", **train_opts: object) -> Path:
    return train(_config(out.parent / "wavy.npz", out, family, **train_opts))


def _weights(folder: Path) -> dict[str, torch.Tensor]:
    return load_file(str(folder / "weights.safetensors"))


def test_device_cpu_is_bit_identical_to_the_default(tmp_path: Path) -> None:
    default = _weights(_train_small(tmp_path / "default", timing_noise=0.1))
    cpu = _weights(_train_small(tmp_path / "cpu", device="cpu", timing_noise=0.1))
    assert default.keys() == cpu.keys()
    assert all(torch.equal(default[k], cpu[k]) for k in default)
    saved = json.loads((tmp_path / "cpu" / "config.json").read_text())["train"]
    assert saved["device"] == "cpu" and saved["precision"] == "fp32" and saved["compile"] is False


def test_cli_train_with_a_missing_device_prints_one_line(tmp_path: Path) -> None:
    cfg = tmp_path / "run.json"
    cfg.write_text(json.dumps(_config(tmp_path / "wavy.npz", tmp_path / "m")))
    device = "cuda" if NO_CUDA else "cuda:99"
    res = subprocess.run([sys.executable, "-m", "demospace", "train", str(cfg), "--device", device],
                         capture_output=True, text=True)
    assert res.returncode == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: train.device:") and "Traceback" not in res.stderr
    assert not (tmp_path / "m" / "weights.safetensors").exists()


def test_cli_sample_refuses_an_unknown_device(tmp_path: Path) -> None:
    folder = _train_small(tmp_path / "m")
    res = subprocess.run([sys.executable, "-m", "demospace", "sample", str(folder), "--z", "0,0", "--device", "tpu",
                          "--out", str(tmp_path / "s.csv")], capture_output=True, text=True)
    assert res.returncode == 2 and "error: device: unknown device 'tpu'" in res.stderr
    assert not (tmp_path / "s.csv").exists()


def test_folders_load_onto_a_requested_device_and_keep_weights_on_the_cpu(tmp_path: Path) -> None:
    folder = _train_small(tmp_path / "m", "timewarp_vae")
    on_meta = load_model(folder, device="meta")
    assert on_meta.device == META and all(p.device == META for p in on_meta.model.parameters())
    on_cpu = load_model(folder, device="cpu")
    assert on_cpu.device == torch.device("cpu")
    z = np.zeros((1, 2), dtype=np.float32)
    assert on_cpu.decode(z).shape == (1, 64, 2)  # numpy in, numpy out
    tensors = _weights(folder)
    assert all(t.device == torch.device("cpu") for t in tensors.values())


def test_a_run_resumes_with_another_device_setting(tmp_path: Path) -> None:
    """train.device may change on --resume (a GPU run continues on a CPU); the loss terms carry on."""
    cfg = _config(tmp_path / "wavy.npz", tmp_path / "m", device="cpu", max_minutes=None)
    cfg["train"]["steps"] = 3
    train(cfg)
    cfg["train"].update(steps=6, device="auto")
    folder = train(cfg, resume=True)
    log = [json.loads(line) for line in (folder / "log.jsonl").read_text().splitlines()]
    assert [r["step"] for r in log] == [1, 2, 3, 4, 5, 6]
    assert json.loads((folder / "metrics.json").read_text())["training"]["steps"] == 6


def test_bf16_autocast_trains_with_float32_weights(tmp_path: Path) -> None:
    folder = _train_small(tmp_path / "m", "timewarp_vae", precision="bf16")
    log = [json.loads(line) for line in (folder / "log.jsonl").read_text().splitlines()]
    assert len(log) == 6 and all(np.isfinite(r["loss"]) for r in log)
    assert all(t.dtype == torch.float32 for t in _weights(folder).values())


def test_image_arrays_move_as_bytes() -> None:
    arr = ImageArray(np.full((5, 1, 4, 4), 50, dtype=np.uint8), divisor=100.0).to(META)
    assert arr.device == META and arr.data.dtype == torch.uint8
    assert arr[torch.tensor([0, 2], device=META)].device == META


def test_module_device_of_a_module_without_weights_is_the_cpu() -> None:
    assert module_device(torch.nn.Identity()) == torch.device("cpu")
    assert module_device(torch.nn.Linear(2, 2).to(META)) == META


# --- sweeps on GPUs -------------------------------------------------------------------------------

def test_workers_per_gpu_from_a_trials_share() -> None:
    assert [workers_per_gpu(g) for g in (0.25, 0.5, 1 / 3, 1.0, 2.0)] == [4, 2, 3, 1, 1]


def test_visible_gpus_follow_cuda_visible_devices(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("CUDA_VISIBLE_DEVICES", "2, 5")
    assert visible_gpus() == ["2", "5"]
    monkeypatch.setenv("CUDA_VISIBLE_DEVICES", "-1")
    assert visible_gpus() == []


def test_local_backend_without_a_visible_gpu_refuses_gpu_trials(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("CUDA_VISIBLE_DEVICES", "")
    with pytest.raises(ConfigError, match=r"resources.gpus: 0.5 per trial asked for, but no CUDA GPU is visible"):
        LocalBackend(gpus=0.5)


def test_local_backend_gives_each_worker_one_gpu_round_robin() -> None:
    """Real spawned pool workers, each reporting the CUDA_VISIBLE_DEVICES it was given."""
    backend = LocalBackend(gpus=0.5, gpu_ids=["3", "7"])
    assert backend.workers == 4 and backend.slots == 4
    pool = backend._pool(4)
    try:
        barrier = multiprocessing.get_context("spawn").Manager().Barrier(4)
        seen = sorted(f.result(timeout=120) for f in [pool.submit(_my_gpu, barrier) for _ in range(4)])
    finally:
        pool.shutdown(wait=True)
    assert seen == ["3", "3", "7", "7"]


def _my_gpu(barrier: object) -> str:
    barrier.wait(timeout=60)  # type: ignore[attr-defined]  # all four workers are alive at once
    return os.environ["CUDA_VISIBLE_DEVICES"]


# --- on a real GPU (skipped without one) -----------------------------------------------------------

@pytest.mark.gpu
@pytest.mark.parametrize("family", ["beta_vae", "timewarp_vae", "image_vae"])
def test_training_on_cuda_loads_on_the_cpu(tmp_path: Path, family: str) -> None:
    if family == "image_vae":
        cfg = {"data": {"source": "images:three_dots", "options": {"n_images": 64}, "val_fraction": 0.25},
               "model": {"family": "image_vae", "latent_dim": 4}, "out": str(tmp_path / "m"),
               "train": {"steps": 5, "batch_size": 8, "progress": False, "tensorboard": False, "device": "cuda"}}
        folder = train(cfg)
    else:
        folder = _train_small(tmp_path / "m", family, device="cuda")
    assert all(t.device == torch.device("cpu") for t in _weights(folder).values())
    if family != "image_vae":
        assert load_model(folder, device="cpu").decode(np.zeros((1, 2))).shape == (1, 64, 2)


@pytest.mark.gpu
def test_a_cuda_run_resumes_on_the_cpu(tmp_path: Path) -> None:
    cfg = _config(tmp_path / "wavy.npz", tmp_path / "m", device="cuda")
    cfg["train"]["steps"] = 3
    train(cfg)
    cfg["train"].update(steps=6, device="cpu")
    folder = train(cfg, resume=True)
    assert json.loads((folder / "metrics.json").read_text())["training"]["steps"] == 6


# --- the image convs' channels-last layout ------------------------------------------------------------

@pytest.mark.parametrize(("method", "detach"), [("fd", True), ("sampled", True), ("sampled", False),
                                               ("jvp", True), ("jvp", False)])
def test_in_place_relus_give_the_same_gradients_as_out_of_place_ones(method: str, detach: bool) -> None:
    """The image networks' ReLUs work in place (a speed-up); every JL1 estimator, forward mode
    included, must see exactly the gradients of the out-of-place network."""
    torch.manual_seed(0)
    options = {"latent_dim": 4, "jacobian_gamma": 0.1, "jacobian": method, "jacobian_detach": detach}
    fast = build_model("image_vae", options)
    plain = build_model("image_vae", options)
    plain.load_state_dict(fast.state_dict())
    relus = [m for m in plain.modules() if isinstance(m, torch.nn.ReLU)]
    assert relus and all(m.inplace for m in relus)
    for m in relus:
        m.inplace = False
    x = (torch.rand(5, 1, 64, 64) > 0.8).float()
    for model in (fast, plain):
        torch.manual_seed(3)
        model.loss({"x": x})["loss"].backward()
    for (name, a), b in zip(fast.named_parameters(), plain.parameters(), strict=True):
        assert a.grad is not None and torch.equal(a.grad, b.grad), name


def test_a_one_channel_image_gives_a_channels_last_first_activation() -> None:
    """A (B, 1, H, W) batch is contiguous in both layouts; the encoder re-strides it (and the
    one-input-channel weight) so the first conv's output is channels-last, as the next layer's
    weights are: a mixed layout cost a copy and a slow ReLU backward per step."""
    model = build_model("image_vae", {"latent_dim": 4})
    seen: list[torch.Tensor] = []
    model.encoder.trunk[0].register_forward_hook(lambda _m, _i, out: seen.append(out))
    model.encode(torch.rand(3, 1, 64, 64))
    assert seen[0].is_contiguous(memory_format=torch.channels_last) and not seen[0].is_contiguous()


def test_channels_last_image_vae_matches_the_nchw_layout_and_saves_plain_weights(tmp_path: Path) -> None:
    from demospace.nn.image import set_memory_format
    from demospace.training import checkpoint as ckpt

    torch.manual_seed(0)
    model = build_model("image_vae", {"latent_dim": 4, "jacobian_gamma": 0.1})
    conv = model.encoder.trunk[2].weight  # (32, 32, 4, 4): the layouts differ
    assert conv.is_contiguous(memory_format=torch.channels_last) and not conv.is_contiguous()
    x = (torch.rand(5, 1, 64, 64) > 0.8).float()
    torch.manual_seed(1)
    fast = model.loss({"x": x})
    nchw = set_memory_format(build_model("image_vae", {"latent_dim": 4, "jacobian_gamma": 0.1}),
                             torch.contiguous_format)
    nchw.load_state_dict(model.state_dict())
    assert nchw.encoder.trunk[2].weight.is_contiguous()
    torch.manual_seed(1)
    plain = nchw.loss({"x": x})
    for key in ("recon", "kl", "jacobian"):
        assert torch.allclose(fast[key], plain[key], rtol=1e-4), key
    ckpt.save_tensors(tmp_path / "w.safetensors", model.state_dict())
    saved = load_file(str(tmp_path / "w.safetensors"))
    assert all(t.is_contiguous() for t in saved.values())


@pytest.mark.parametrize("layout", [torch.channels_last, torch.contiguous_format])
def test_the_gemm_image_layer_matches_conv_transpose2d(layout: torch.memory_format) -> None:
    """The A.2 decoder's image layer takes torch's im2col + GEMM kernel on the CPU (faster there);
    its output and all three gradients must be those of nn.ConvTranspose2d (float64)."""
    from demospace.nn.image import ImageLayer

    torch.manual_seed(0)
    layer = ImageLayer(32, 1, 4, stride=2, padding=1).double()
    ref = torch.nn.ConvTranspose2d(32, 1, 4, stride=2, padding=1).double()
    ref.load_state_dict(layer.state_dict())
    x = torch.randn(3, 32, 8, 8, dtype=torch.float64).to(memory_format=layout)
    xa, xb = x.clone().requires_grad_(), x.clone().requires_grad_()
    out, expected = layer(xa), ref(xb)
    assert out.grad_fn is not None and "SlowConvTranspose2D" in out.grad_fn.name()
    assert torch.allclose(out, expected, atol=1e-12)
    g = torch.randn_like(expected)
    out.backward(g)
    expected.backward(g)
    assert torch.allclose(xa.grad, xb.grad, atol=1e-12)
    for (name, a), b in zip(layer.named_parameters(), ref.parameters(), strict=True):
        assert torch.allclose(a.grad, b.grad, atol=1e-10), name


def test_the_image_layer_takes_the_ordinary_path_where_the_gemm_kernel_cannot_go() -> None:
    """No forward-mode formula: under jvp (the JL1 jvp estimator) and vmap it falls back, with the
    same values; the 16 x 16 table's stride-1 image layer and the switch-off keep oneDNN's path."""
    from torch.func import jvp, vmap

    import demospace.nn.image as image

    torch.manual_seed(0)
    layer = image.ImageLayer(32, 1, 4, stride=2, padding=1).double()
    x, v = torch.randn(2, 32, 8, 8, dtype=torch.float64), torch.randn(2, 32, 8, 8, dtype=torch.float64)
    value, tangent = jvp(layer, (x,), (v,))
    assert torch.allclose(value, layer(x)) and torch.allclose(tangent, layer(v) - layer.bias.view(1, -1, 1, 1))
    batched = vmap(layer, in_dims=1, out_dims=1)(torch.stack([x, v], 1))
    assert torch.allclose(batched[:, 1], layer(v))
    small = build_model("image_vae", {"latent_dim": 4, "image_size": 16})
    assert "SlowConvTranspose2D" not in small.decode_logits(torch.zeros(1, 4)).grad_fn.name()
    big = build_model("image_vae", {"latent_dim": 4})
    assert "SlowConvTranspose2D" in big.decode_logits(torch.zeros(1, 4)).grad_fn.name()
    image.GEMM_IMAGE_LAYER = False
    try:
        assert "SlowConvTranspose2D" not in big.decode_logits(torch.zeros(1, 4)).grad_fn.name()
    finally:
        image.GEMM_IMAGE_LAYER = True


def test_the_image_layer_under_cpu_bf16_autocast_is_the_ordinary_layer() -> None:
    """train.precision: bf16 runs the loss under autocast; the GEMM kernel has no autocast rule (it
    would get a bf16 input with fp32 weights), so the layer must take the ordinary path there."""
    import demospace.nn.image as image

    torch.manual_seed(0)
    model = build_model("image_vae", {"latent_dim": 4})
    z = torch.randn(2, 4)
    outs = []
    for flag in (True, False):
        image.GEMM_IMAGE_LAYER = flag
        try:
            with torch.autocast("cpu", dtype=torch.bfloat16):
                outs.append(model.decode_logits(z))
        finally:
            image.GEMM_IMAGE_LAYER = True
    assert outs[0].dtype == outs[1].dtype == torch.bfloat16 and torch.equal(outs[0], outs[1])


def _up_pair(cin: int = 6, cout: int = 4) -> tuple[torch.nn.Module, torch.nn.Module]:
    from demospace.nn.image import UpLayer

    torch.manual_seed(0)
    layer = UpLayer(cin, cout, 4, stride=2, padding=1).double()
    ref = torch.nn.ConvTranspose2d(cin, cout, 4, stride=2, padding=1).double()
    ref.load_state_dict(layer.state_dict())
    return layer, ref


@pytest.mark.parametrize("layout", [torch.channels_last, torch.contiguous_format])
def test_the_up_layer_matches_conv_transpose2d(layout: torch.memory_format) -> None:
    """The decoder's stride-2 transposed convs compute their backward pass as the adjoint conv2d on the
    CPU; output and all three gradients must be nn.ConvTranspose2d's (float64), the first and second
    derivatives must pass torch's numerical checks, and the layout must be kept."""
    layer, ref = _up_pair()
    x = torch.randn(3, 6, 5, 5, dtype=torch.float64).to(memory_format=layout)
    xa, xb = x.clone().requires_grad_(), x.clone().requires_grad_()
    out, expected = layer(xa), ref(xb)
    assert out.grad_fn is not None and "_UpConv" in out.grad_fn.name()
    assert torch.allclose(out, expected, atol=1e-12)
    g = torch.randn_like(expected).to(memory_format=layout)
    out.backward(g)
    expected.backward(g)
    assert torch.allclose(xa.grad, xb.grad, atol=1e-12)
    assert xa.grad.is_contiguous(memory_format=layout)
    for (name, a), b in zip(layer.named_parameters(), ref.parameters(), strict=True):
        assert torch.allclose(a.grad, b.grad, atol=1e-10), name
    small = torch.randn(2, 6, 3, 3, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(layer, (small,))
    assert torch.autograd.gradgradcheck(layer, (small,))


def test_a_partial_backward_through_the_up_layer_computes_only_what_it_is_asked_for() -> None:
    """Inside `input_gradients_only` (the JL1 penalty's input-only pass to z) the layer must give the
    ordinary layer's input gradient and run no weight-gradient kernel; outside, it computes both."""
    from torch.utils._python_dispatch import TorchDispatchMode

    from demospace.nn.eager import input_gradients_only

    layer, ref = _up_pair()
    x = torch.randn(2, 6, 5, 5, dtype=torch.float64, requires_grad=True)
    h = x * 1.5  # an intermediate input, as in the decoder
    calls: list[str] = []

    class Record(TorchDispatchMode):
        def __torch_dispatch__(self, func, types, args=(), kwargs=None):
            calls.append(str(func))
            return func(*args, **(kwargs or {}))

    out = layer(h)
    g = torch.randn_like(out)
    with Record(), input_gradients_only():
        (gx,) = torch.autograd.grad(out, x, g, retain_graph=True)
    (expected,) = torch.autograd.grad(ref(h), x, g, retain_graph=True)
    assert torch.allclose(gx, expected, atol=1e-12)
    assert not any("convolution_backward" in c for c in calls), calls
    with Record():
        out.backward(g)
    assert sum("convolution_backward" in c for c in calls) == 1 and layer.weight.grad is not None


def test_the_up_layer_takes_the_ordinary_path_where_its_backward_cannot_go() -> None:
    """jvp and vmap (the JL1 jvp estimator), no_grad, the 16 x 16 table's layers with output padding,
    bf16 autocast and the switch-off keep torch's own transposed conv, with the same values."""
    from torch.func import jvp, vmap

    import demospace.nn.image as image

    layer, ref = _up_pair()
    x, v = torch.randn(2, 6, 5, 5, dtype=torch.float64), torch.randn(2, 6, 5, 5, dtype=torch.float64)
    value, tangent = jvp(layer, (x,), (v,))
    assert torch.allclose(value, ref(x)) and torch.allclose(tangent, ref(v) - ref.bias.view(1, -1, 1, 1))
    assert torch.allclose(vmap(layer, in_dims=1, out_dims=1)(torch.stack([x, v], 1))[:, 1], ref(v))
    big = build_model("image_vae", {"latent_dim": 4})
    z = torch.zeros(1, 4, requires_grad=True)
    names = [m.__class__.__name__ for m in big.modules()]
    assert names.count("UpLayer") == 3 and names.count("ImageLayer") == 1

    def up_nodes(out: torch.Tensor) -> int:
        seen, todo, count = set(), [out.grad_fn], 0
        while todo:
            node = todo.pop()
            if node is None or node in seen:
                continue
            seen.add(node)
            count += "_UpConv" in node.name()
            todo += [n for n, _ in node.next_functions]
        return count

    assert up_nodes(big.decode_logits(z)) == 3
    small = build_model("image_vae", {"latent_dim": 4, "image_size": 16})
    assert up_nodes(small.decode_logits(z)) == 0  # A.3: output_padding 1
    with torch.no_grad():
        assert big.decode_logits(z).grad_fn is None
    image.SPLIT_UP_BACKWARD = False
    try:
        assert up_nodes(big.decode_logits(z)) == 0
    finally:
        image.SPLIT_UP_BACKWARD = True
    with torch.autocast("cpu", dtype=torch.bfloat16):
        assert up_nodes(big.decode_logits(z)) == 0
