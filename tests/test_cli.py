"""End-to-end CLI: load -> train a few steps -> evaluate -> sample -> sweep-latent -> info."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest


def cli(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    proc = subprocess.run([sys.executable, "-m", "demospace", *args], capture_output=True,
                          text=True, timeout=300)
    if check and proc.returncode != 0:
        raise AssertionError(f"demospace {' '.join(args)} failed:\n{proc.stdout}\n{proc.stderr}")
    return proc


@pytest.fixture
def config(tmp_path: Path, wavy_npz: Path) -> Path:
    p = tmp_path / "run.yaml"
    p.write_text(f"""
data: {{source: {wavy_npz}, val_fraction: 0.25}}
model: {{family: beta_vae, latent_dim: 2, beta: 0.01}}
train: {{steps: 20, batch_size: 8, lr: 1.0e-3, progress: false, tensorboard: false}}
out: {tmp_path / 'model'}
""")
    return p


@pytest.mark.slow
def test_end_to_end(tmp_path: Path, config: Path, wavy_npz: Path) -> None:
    out = cli("train", str(config), "--set", "model.beta=0.02")
    model = tmp_path / "model"
    assert "A-RMSE" in out.stdout and (model / "weights.safetensors").exists()
    assert json.loads((model / "config.json").read_text())["model"]["beta"] == 0.02

    ev = cli("evaluate", str(model), str(wavy_npz), "--out", str(tmp_path / "ev.json"))
    result = json.loads((tmp_path / "ev.json").read_text())
    assert set(result["splits"]) == {"train", "val"}  # the training file: its own split
    assert result["splits"]["val"]["armse"] > 0 and "rate_bits" in result["splits"]["val"]
    assert "log2 KL" in ev.stdout

    scored = json.loads(cli("evaluate", str(model), str(wavy_npz), "--key", "test", "--json").stdout)
    assert set(scored["splits"]) == {"data"} and scored["splits"]["data"]["n"] == 8  # all test demos

    cli("sample", str(model), "--z", "0,0", "--z", "1,-1", "--out", str(tmp_path / "s.csv"))
    rows = (tmp_path / "s.csv").read_text().splitlines()
    # issue 18: time in seconds, with the duration it assumed (1 s for a plain model folder) in the column name
    assert rows[0] == "sample,time_s(duration=1s),x,y,z1,z2" and len(rows) == 1 + 2 * 200
    cli("sample", str(model), "--random", "3", "--timesteps", "50", "--out", str(tmp_path / "s.npz"))
    with np.load(tmp_path / "s.npz") as f:
        assert f["trajectories"].shape == (3, 50, 2)

    cli("sweep-latent", str(model), "--out", str(tmp_path / "sweep.png"))
    assert (tmp_path / "sweep.png").read_bytes()[:4] == b"\x89PNG"

    info = cli("info", str(model), "--json")
    facts = json.loads(info.stdout)
    assert facts["family"] == "beta_vae" and facts["latent_dim"] == 2

    cli("report", str(model), "--out", str(tmp_path / "report"))
    assert "latent_sweeps.png" in (tmp_path / "report" / "index.html").read_text()
    import shutil

    shutil.copytree(model, tmp_path / "model_b")
    cli("report", str(model), str(tmp_path / "model_b"), "--out", str(tmp_path / "both"))
    index = (tmp_path / "both" / "index.html").read_text()
    assert "model/index.html" in index and "model_b/index.html" in index
    assert (tmp_path / "both" / "model_b" / "reconstructions.png").exists()

    described = cli("data", str(wavy_npz))
    assert "24 demonstrations" in described.stdout


@pytest.mark.parametrize(
    ("args", "fragment"),
    [
        (["evaluate", "nowhere", "x.npz"], "no such model folder"),
        (["train", "missing.yaml"], "config file not found"),
        (["data", "nothing.npz"], "nothing.npz"),
    ],
)
def test_user_errors_are_one_line_without_traceback(args, fragment) -> None:
    proc = cli(*args, check=False)
    assert proc.returncode == 2
    assert fragment in proc.stderr and "Traceback" not in proc.stderr


@pytest.mark.slow
def test_bad_config_key_and_bad_latent(tmp_path: Path, config: Path) -> None:
    proc = cli("train", str(config), "--set", "train.lrr=1", check=False)
    assert proc.returncode == 2 and "train.lrr" in proc.stderr and "Traceback" not in proc.stderr
    cli("train", str(config))
    proc = cli("sample", str(tmp_path / "model"), "--z", "1,2,3", check=False)
    assert proc.returncode == 2 and "2 latent dimensions" in proc.stderr
    proc = cli("sample", str(tmp_path / "model"), "--z", "a,b", check=False)
    assert proc.returncode == 2 and "--z 'a,b': not a list of numbers" in proc.stderr
    proc = cli("evaluate", str(tmp_path / "model"), "lasa:Angle", "--units", "metres", check=False)
    assert proc.returncode == 2 and "--units 'metres'" in proc.stderr and "Traceback" not in proc.stderr
    (tmp_path / "afile").write_text("")  # an output path under a file cannot be written: one line, no traceback
    proc = cli("sample", str(tmp_path / "model"), "--out", str(tmp_path / "afile" / "dir.csv"), check=False)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr and "afile" in proc.stderr
    cli("sample", str(tmp_path / "model"), "--out", str(tmp_path / "new" / "dir.csv"))  # new folders are made
    assert (tmp_path / "new" / "dir.csv").is_file()
