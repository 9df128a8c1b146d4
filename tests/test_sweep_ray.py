"""The Ray backend on a local Ray instance (real Ray, real worker processes): the same rows as the
local backend for the same seeds, failures recorded, and a Ray started (and stopped) by the sweep."""

from __future__ import annotations

import pytest
import typer
import yaml
from typer.testing import CliRunner

from demospace.sweep import read_results, run_sweep
from demospace.sweep.commands import register

ray = pytest.importorskip("ray", reason="the Ray backend needs `pip install demospace[ray]`")

from test_sweep import sweep_dict, tiny_npz  # noqa: E402  (after the skip: same sweep as the local tests)

pytestmark = pytest.mark.slow  # a real Ray cluster: seconds per test

#: columns that depend on the machine or the clock, not on what was computed
VARYING = {"wall_seconds", "train_seconds"}


def _same(rows: list[dict]) -> list[dict]:
    return [{k: v for k, v in r.items() if k not in VARYING} for r in rows]


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    return tiny_npz(tmp_path_factory.mktemp("data") / "tiny.npz")


def test_cli_ray_backend_starts_and_stops_its_own_ray(tmp_path, data) -> None:
    assert not ray.is_initialized()
    path = tmp_path / "own.yaml"
    raw = sweep_dict(data, tmp_path / "own", steps=3)
    raw["grid"] = {"model.beta": [0.01, 0.1]}
    path.write_text(yaml.safe_dump({**raw, "seeds": 1}))
    app = typer.Typer()
    register(app)
    out = CliRunner().invoke(app, ["sweep", str(path), "--backend", "ray", "--workers", "2", "--no-progress"])
    assert out.exit_code == 0, out.output
    assert "backend ray" in out.output and "2 finished" in out.output
    assert not ray.is_initialized()  # the Ray it started for the run is shut down
    local = run_sweep(path, out=tmp_path / "own_local", workers=0, progress=False)
    assert _same(read_results(tmp_path / "own")) == _same(local.rows)


@pytest.fixture(scope="module")
def local_ray():
    ray.init(num_cpus=2, include_dashboard=False, _node_ip_address="127.0.0.1", log_to_driver=False)
    yield ray
    ray.shutdown()


def test_ray_gives_the_same_rows_as_local(local_ray, tmp_path, data) -> None:
    raw = sweep_dict(data, tmp_path / "x")
    on_ray = run_sweep(raw, out=tmp_path / "ray", backend="ray", progress=False)
    assert local_ray.is_initialized()  # an existing Ray is used, and left running
    local = run_sweep(raw, out=tmp_path / "local", workers=0, progress=False)
    assert on_ray.counts == local.counts == {"finished": 8}
    rows_ray, rows_local = read_results(tmp_path / "ray"), read_results(tmp_path / "local")
    assert len(rows_ray) == 8 and _same(rows_ray) == _same(rows_local)
    assert all(r["wall_seconds"] > 0 for r in rows_ray)
    # re-running on Ray trains nothing again
    again = run_sweep(raw, out=tmp_path / "ray", backend="ray", progress=False)
    assert again.counts == {"finished": 8} and all(r["attempts"] == 1 for r in again.rows)


def test_failing_trial_on_ray_is_recorded(local_ray, tmp_path, data) -> None:
    raw = sweep_dict(data, tmp_path / "f", steps=5)
    raw.update(grid={"train.lr": [1.0e-3, 1.0e12]}, seeds=1)
    result = run_sweep(raw, backend="ray", progress=False)
    rows = {r["train.lr"]: r for r in result.rows}
    assert result.counts == {"finished": 1, "failed": 1}
    assert rows[1e12]["status"] == "failed" and "is nan" in rows[1e12]["error"]
    assert read_results(result.folder)[1]["error"] == rows[1e12]["error"]
