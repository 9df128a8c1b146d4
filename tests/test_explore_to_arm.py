"""The system's chain, as a user runs it (dissertation ch. 1, 5.4): train (short) -> library add ->
library validate -> an export through the explorer's HTTP API -> `robot plan <export>` ->
`robot simulate` -> ROS 2 goal and bag files, everything after training from another working
directory, and every limit check passing with its margins printed."""

from __future__ import annotations

import http.client
import json
import os
import re
import shutil
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

pytest.importorskip("mujoco")
pytest.importorskip("casadi")
pytest.importorskip("rosbags")

from demospace.cli import app  # noqa: E402
from demospace.explore import Explorer, make_server, start_in_thread  # noqa: E402
from demospace.robot.plan import Plan  # noqa: E402
from demospace.robot.ros import read_bag  # noqa: E402

FORK = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "fork_yarn" / "train.npz"
pytestmark = [pytest.mark.slow, pytest.mark.skipif(not FORK.exists(), reason="fork_yarn data not available")]


def run(*args: str, code: int = 0) -> str:
    res = CliRunner().invoke(app, list(args))
    assert res.exit_code == code, res.output
    assert "Traceback" not in res.output
    return res.output


def test_from_training_to_a_bag_through_the_explorer(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    work, elsewhere = tmp_path / "work", tmp_path / "elsewhere"
    (work / "data").mkdir(parents=True)
    elsewhere.mkdir()
    shutil.copy(FORK, work / "data" / "train.npz")
    (work / "fork.yaml").write_text(
        "data: {source: data/train.npz, val_fraction: 0.25}\n"
        "model: {family: beta_vae, latent_dim: 3, beta: 0.01}\n"
        "train: {steps: 200, batch_size: 32, lr: 0.001, progress: false, tensorboard: false}\n")
    monkeypatch.chdir(work)  # trained with a data path relative to this folder ...
    run("train", "fork.yaml", "--out", "runs/fork")
    monkeypatch.chdir(elsewhere)  # ... and used from another one
    lib = str(tmp_path / "library")
    run("library", "add", str(work / "runs" / "fork"), "--task", "pick up yarn with a fork", "--name", "fork",
        "--library", lib)
    out = run("library", "validate", "fork", "--max-speed", "2", "--duration", "4", "--samples", "300",
              "--library", lib)
    assert "timing" in out  # says that the planner owns the executed timing

    explorer = Explorer("fork", library=lib, export_dir=elsewhere / "exports")
    assert explorer.source.validated
    srv = make_server(explorer, port=0)
    start_in_thread(srv)
    try:
        host, port = srv.server_address[:2]
        conn = http.client.HTTPConnection(host, port, timeout=30)
        centre = [float(v) for v in explorer.box.centre]
        conn.request("POST", "/api/export", body=json.dumps({"z": centre, "formats": ["json"]}),
                     headers={"Content-Type": "application/json"})
        res = conn.getresponse()
        body = json.loads(res.read())
        conn.close()
    finally:
        srv.shutdown()
        srv.server_close()
    assert res.status == 200, body
    export = Path(body["files"]["json"])

    out = run("robot", "plan", str(export), "--library", lib, "--out", "plan.json", "--goal", "goal.yaml",
              "--bag", "bag", "--grid", "60")
    margins = dict(re.findall(r"(speed|accel|torque) (-?\d+\.\d+)", out.split("margins", 1)[1].splitlines()[0]))
    assert set(margins) == {"speed", "accel", "torque"} and all(float(v) >= 0 for v in margins.values()), out
    assert "min clearance" in out

    plan = Plan.load("plan.json")
    assert plan.source["export"] == str(export) and plan.source["box_validated"]
    np.testing.assert_allclose(plan.source["z"], centre, atol=1e-9)
    assert plan.timing.boundary == "rest" and plan.timing.sd[0] == 0 and plan.timing.sd[-1] == 0
    doc = json.loads(Path("plan.json").read_text())
    traj = doc["joint_trajectory"]
    assert set(traj) == {"header", "joint_names", "points"}
    assert set(traj["points"][0]) == {"positions", "velocities", "accelerations", "effort", "time_from_start"}
    assert os.path.isfile("goal.yaml")
    bag = read_bag("bag")
    assert len(bag["points"]) == len(traj["points"])

    out = run("robot", "simulate", "plan.json")
    assert "exported trajectory points" in out and "tracking error" in out

    outside = [v + 10 * w for v, w in zip(centre, explorer.box.widths, strict=True)]
    out = run("robot", "plan", "fork", "--library", lib, "--z", ",".join(f"{v:g}" for v in outside), code=2)
    assert "outside the validated box" in out
