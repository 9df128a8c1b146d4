"""`write_trajectories`: the CSV and NPZ files of `demospace sample` and `demospace search`."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from demospace.data.writers import write_trajectories
from demospace.errors import DemospaceError

TIMES = np.linspace(0, 1, 4)


def test_a_batch_as_csv_has_sample_and_latent_columns(tmp_path: Path) -> None:
    traj = np.arange(2 * 4 * 2, dtype=float).reshape(2, 4, 2) / 7
    z = np.array([[0.5, -1.0], [2.0, 3.0]])
    path = write_trajectories(tmp_path / "s.csv", TIMES, traj, ["x", "y"], z)
    rows = path.read_text().splitlines()
    assert rows[0] == "sample,time,x,y,z1,z2" and len(rows) == 1 + 2 * 4
    table = np.loadtxt(path, delimiter=",", skiprows=1)
    np.testing.assert_array_equal(table[:, 0], [0] * 4 + [1] * 4)
    np.testing.assert_allclose(table[:, 1], np.tile(TIMES, 2), atol=1e-6)
    np.testing.assert_allclose(table[:, 2:4], traj.reshape(-1, 2), rtol=1e-7)
    np.testing.assert_allclose(table[:, 4:], np.repeat(z, 4, axis=0))


def test_one_trajectory_as_csv_is_time_and_channels(tmp_path: Path) -> None:
    traj = np.ones((4, 3))
    rows = write_trajectories(tmp_path / "one.csv", TIMES, traj, ["a", "b", "c"], np.zeros(2)).read_text()
    assert rows.splitlines()[0] == "time,a,b,c" and rows.splitlines()[1] == "0.000000,1,1,1"


def test_npz_keys(tmp_path: Path) -> None:
    traj = np.zeros((3, 4, 2))
    with np.load(write_trajectories(tmp_path / "b.npz", TIMES, traj, ["x", "y"], np.ones((3, 2)))) as f:
        assert f["trajectories"].shape == (3, 4, 2) and f["z"].shape == (3, 2) and f["channels"].tolist() == ["x", "y"]
    with np.load(write_trajectories(tmp_path / "o.npz", TIMES, traj[0], ["x", "y"], np.ones(2))) as f:
        assert f["trajectory"].shape == (4, 2) and f["z"].tolist() == [1.0, 1.0] and f["times"].shape == (4,)


def test_bad_names_and_shapes_are_user_errors(tmp_path: Path) -> None:
    with pytest.raises(DemospaceError, match=r"--out .*s\.txt: use a \.csv or \.npz"):
        write_trajectories(tmp_path / "s.txt", TIMES, np.zeros((4, 2)), ["x", "y"])
    with pytest.raises(DemospaceError, match="do not match 4 times and 3 channels"):
        write_trajectories(tmp_path / "s.csv", TIMES, np.zeros((4, 2)), ["x", "y", "z"])
    assert not (tmp_path / "s.txt").exists() and not (tmp_path / "s.csv").exists()
