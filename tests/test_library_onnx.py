"""ONNX export: onnxruntime's output equals PyTorch's (TrainedModel.decode) within 1e-5."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from conftest import FORK, wavy

from demospace.api import train
from demospace.library import ExportError, Library, SafetyLimits, export_onnx
from demospace.trained import load_model

pytestmark = pytest.mark.slow  # each test trains a model and runs the ONNX exporter

onnx = pytest.importorskip("onnx")
ort = pytest.importorskip("onnxruntime")
pytest.importorskip("onnxscript")

SMALL_TW = {"g_hidden": [32, 32], "t_hidden": [16], "m": 8, "k": 10, "enc_channels": [8, 8, 8, 8],
            "temporal_channels": [8, 8, 8, 8, 8, 8]}
SMALL_BV = {"enc_channels": [8, 8, 8, 8], "dec_fc": 200, "dec_start_channels": 8, "dec_channels": [8, 8]}


def _train(root: Path, name: str, source: Path, family: str, latent_dim: int, **model) -> Path:
    return train({"data": {"source": str(source), "val_fraction": 0.25},
                  "model": {"family": family, "latent_dim": latent_dim, **model},
                  "train": {"steps": 8, "batch_size": 8, "lr": 1e-3, "progress": False, "tensorboard": False},
                  "out": str(root / name)})


@pytest.fixture(scope="module")
def root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("onnx")
    np.savez(root / "wavy.npz", train=wavy().values)
    return root


def _compare(folder: Path, path: Path, box_lo: np.ndarray, box_hi: np.ndarray) -> float:
    trained = load_model(folder)
    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    rng = np.random.default_rng(0)
    worst = 0.0
    for batch, t in ((1, np.linspace(0, 1, trained.n_steps)), (17, np.linspace(0, 1, 57)),
                     (5, np.sort(rng.uniform(0, 1, 200)))):
        z = rng.uniform(box_lo, box_hi, size=(batch, len(box_lo))).astype(np.float32)
        t = t.astype(np.float32)
        got = sess.run(["trajectory"], {"z": z, "t": t})[0]
        want = trained.decode(z, t)
        assert got.shape == want.shape == (batch, len(t), len(trained.channels))
        worst = max(worst, float(np.abs(got - want).max()))
    return worst


@pytest.mark.parametrize(("family", "model"), [("timewarp_vae", SMALL_TW),
                                               ("timewarp_vae", {**SMALL_TW, "g_grid": 64}),
                                               ("beta_vae", SMALL_BV),
                                               ("curv_vae", {"enc_hidden": [32], "dec_hidden": [32]})])
def test_onnx_matches_pytorch_2d(root: Path, family: str, model: dict) -> None:
    name = f"{family}_{model.get('g_grid', 'exact')}"
    folder = _train(root, name, root / "wavy.npz", family, 2, **model)
    path = export_onnx(folder, root / f"{name}.onnx")
    trained = load_model(folder)
    box = trained.default_box()[0]
    assert _compare(folder, path, box.lo, box.hi) <= 1e-5
    meta = {p.key: p.value for p in onnx.load(str(path)).metadata_props}
    assert json.loads(meta["demospace.latent_box"]) == box.to_dict()
    assert meta["demospace.latent_box_validated"] == "false"
    assert json.loads(meta["demospace.channels"]) == trained.channels
    assert meta["demospace.family"] == family


def test_onnx_of_a_validated_pose_entry_carries_its_box(root: Path) -> None:
    if not FORK.exists():
        pytest.skip("fork_yarn data not available (../shared/data/fork_yarn/train.npz)")
    folder = _train(root, "fork", FORK, "timewarp_vae", 3, g_grid=64, **SMALL_TW)
    lib = Library(root / "lib")
    lib.add(folder, task="pick up yarn with a fork", tags=["fork"], name="fork", demos=False)
    entry, _ = lib.validate("fork", SafetyLimits(workspace={"x": (0.0, 1.0), "y": (0.0, 1.5), "z": (-0.5, 0.5)},
                                                 max_speed=10.0, duration=5.0), n_samples=2000)
    path = export_onnx("fork", root / "fork.onnx", library=lib)
    box = entry.box()
    assert _compare(entry.model_folder, path, box.lo, box.hi) <= 1e-5
    meta = {p.key: p.value for p in onnx.load(str(path)).metadata_props}
    assert json.loads(meta["demospace.latent_box"]) == box.to_dict()
    assert meta["demospace.latent_box_validated"] == "true" and meta["demospace.model_id"] == "library:fork"
    assert json.loads(meta["demospace.limits"])["max_speed"] == 10.0
    assert meta["demospace.task"] == "pick up yarn with a fork"


def test_onnx_graph_flags_latents_outside_the_box(root: Path) -> None:
    """The box is in the graph: inside_box (batch,) is False for z = 100, for NaN and just outside a
    bound, True inside; the trajectory is not clamped (z = 100 decodes far away, hence the flag)."""
    folder = train({"data": {"source": str(root / "wavy.npz"), "val_fraction": 0.25},
                    "model": {"family": "pca", "latent_dim": 2}, "train": {"progress": False},
                    "out": str(root / "pca")})
    lib = Library(root / "lib_pca")
    lib.add(folder, task="draw a wave", name="wave", demos=False)
    entry, _ = lib.validate("wave", SafetyLimits(workspace={"x": (-100.0, 100.0)}), n_samples=500)
    box = entry.box()
    path = export_onnx(entry.path / "model", root / "pca.onnx")  # the inner folder: the entry's validated box
    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    assert [o.name for o in sess.get_outputs()] == ["trajectory", "inside_box"]
    lo, hi = box.lo.astype(np.float32), box.hi.astype(np.float32)
    z = np.stack([box.centre, box.lo, box.hi, [100.0, 100.0], [np.nan, 0.0],
                  [np.nextafter(hi[0], np.float32(np.inf)), box.centre[1]],
                  [np.nextafter(lo[0], np.float32(-np.inf)), box.centre[1]]]).astype(np.float32)
    t = np.linspace(0, 1, 50, dtype=np.float32)
    traj, inside = sess.run(["trajectory", "inside_box"], {"z": z, "t": t})
    assert inside.dtype == np.bool_ and inside.shape == (7,)
    np.testing.assert_array_equal(inside[[0, 3, 4, 5, 6]], [True, False, False, False, False])
    assert (inside[1:3] == box.contains(z[1:3].astype(float))).all()  # bounds rounded inwards, never outwards
    clamped = load_model(folder).decode(np.clip(z[3], box.lo, box.hi), t)[0]
    assert np.abs(traj[3] - clamped).max() > 1.0  # not clamped: z = 100 decodes far from anything in the box
    meta = {p.key: p.value for p in onnx.load(str(path)).metadata_props}
    assert "inside_box" in meta["demospace.box_output"] and "not clamped" in meta["demospace.box_output"]
    assert json.loads(meta["demospace.latent_box"]) == box.to_dict()
    assert meta["demospace.latent_box_validated"] == "true"


def test_onnx_export_refuses_bad_names(root: Path) -> None:
    folder = root / "timewarp_vae_exact"
    if not folder.exists():
        folder = _train(root, "timewarp_vae_exact", root / "wavy.npz", "timewarp_vae", 2, **SMALL_TW)
    with pytest.raises(ExportError, match=".onnx"):
        export_onnx(folder, root / "model.bin")
