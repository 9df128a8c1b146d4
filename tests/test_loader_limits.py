"""Loaders refuse corrupt, oversized and channel-less files with one DataError (real files, no mocks)."""

from __future__ import annotations

import io
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from demospace.data.loaders import load_lerobot, load_npz, load_robomimic
from demospace.data.trajectories import Trajectories
from demospace.errors import DataError


# --------------------------------------------------------------------------- npz
def test_npz_corrupt_deflate_stream_names_the_member(tmp_path: Path) -> None:
    f = tmp_path / "c.npz"
    np.savez_compressed(f, train=np.random.default_rng(0).random((50, 100, 3)))
    raw = bytearray(f.read_bytes())
    for i in range(200, 400):  # inside the deflate stream of train.npy
        raw[i] ^= 0xFF
    f.write_bytes(bytes(raw))
    with pytest.raises(DataError, match=r"key 'train' cannot be read; the file looks truncated or corrupt"):
        load_npz(f)


def test_npz_huge_header_is_refused_before_loading(tmp_path: Path) -> None:
    header = io.BytesIO()
    np.lib.format.write_array_header_1_0(
        header, {"descr": "<f8", "fortran_order": False, "shape": (10**6, 10**6, 3)})
    f = tmp_path / "huge.npz"
    with zipfile.ZipFile(f, "w") as z:  # about 1 KB that claims 21.8 TiB
        z.writestr("train.npy", header.getvalue() + b"\0" * 800)
    with pytest.raises(DataError, match=r"huge\.npz, key 'train'.*more than the 4 GiB"):
        load_npz(f)


def test_npz_pose_mean_as_strings(tmp_path: Path) -> None:
    f = tmp_path / "s.npz"
    np.savez(f, train=np.random.default_rng(0).random((5, 20, 2)), pose_mean=np.array(["a", "b"]),
             pose_scaling=np.ones((1, 2)))
    with pytest.raises(DataError, match=r"pose_mean: values are text"):
        load_npz(f)


# --------------------------------------------------------------------------- robomimic
def _good_demos(f: Any) -> None:
    rng = np.random.default_rng(0)
    for i in range(3):
        f.create_dataset(f"data/demo_{i}/obs/robot0_eef_pos", data=rng.random((10, 3)))


def test_robomimic_huge_dataset_is_refused_before_reading(tmp_path: Path) -> None:
    h5py = pytest.importorskip("h5py")
    f = tmp_path / "huge.hdf5"
    with h5py.File(f, "w") as fh:  # a few KB declaring (1e11, 3) float64, never written
        fh.create_dataset("data/demo_0/obs/robot0_eef_pos", shape=(10**11, 3), dtype="f8", chunks=(1024, 3))
    with pytest.raises(DataError, match=r"'robot0_eef_pos'.*more than the 4 GiB"):
        load_robomimic(f)


def test_robomimic_empty_dataspace_is_called_empty(tmp_path: Path) -> None:
    h5py = pytest.importorskip("h5py")
    f = tmp_path / "empty.hdf5"
    with h5py.File(f, "w") as fh:
        fh.create_dataset("data/demo_0/obs/robot0_eef_pos", data=h5py.Empty("f8"))
    with pytest.raises(DataError, match=r"'robot0_eef_pos' is an empty dataset \(no dataspace"):
        load_robomimic(f)


@pytest.mark.parametrize(("layout", "phrase"), [
    ("mask_dataset", r"'mask' is an array, not a group of filter keys"),
    ("key_group", r"mask/train is a group .*not an array of demo names"),
])
def test_robomimic_filter_key_mask_of_the_wrong_kind(tmp_path: Path, layout: str, phrase: str) -> None:
    h5py = pytest.importorskip("h5py")
    f = tmp_path / f"{layout}.hdf5"
    with h5py.File(f, "w") as fh:
        _good_demos(fh)
        if layout == "mask_dataset":
            fh.create_dataset("mask", data=[1, 2])
        else:
            fh.create_group("mask/train/sub")
    with pytest.raises(DataError, match=phrase):
        load_robomimic(f, filter_key="train")


# --------------------------------------------------------------------------- lerobot
def _write_parquet(path: Path, state: Any, episode_index: Any) -> None:
    pa = pytest.importorskip("pyarrow")
    pq = pytest.importorskip("pyarrow.parquet")
    n = len(episode_index)
    path.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(pa.table({"observation.state": state, "timestamp": pa.array(np.arange(n) / 10),
                             "episode_index": pa.array(episode_index)}), path)


def test_lerobot_episode_index_beyond_int_range(tmp_path: Path) -> None:
    pa = pytest.importorskip("pyarrow")
    f = tmp_path / "ds" / "data" / "chunk-000" / "episode_000000.parquet"
    _write_parquet(f, pa.array([[float(i), 2.0 * i] for i in range(10)]), np.full(10, 1e20))
    with pytest.raises(DataError, match=r"row 0 .*episode_index 1e\+20 is not a whole number in \[0, 2\*\*53\)"):
        load_lerobot(tmp_path / "ds")


# --------------------------------------------------------------------------- zero channels
def _zero_channel_source(kind: str, tmp_path: Path) -> Trajectories:
    if kind == "trajectories":
        return Trajectories(np.zeros((5, 20, 0)), ())
    if kind == "npz":
        f = tmp_path / "z.npz"
        np.savez(f, train=np.zeros((5, 20, 0)))
        return load_npz(f)
    if kind == "robomimic":
        h5py = pytest.importorskip("h5py")
        f = tmp_path / "z.hdf5"
        with h5py.File(f, "w") as fh:
            fh.create_dataset("data/demo_0/obs/robot0_eef_pos", data=np.zeros((10, 0)))
        return load_robomimic(f)
    pa = pytest.importorskip("pyarrow")
    f = tmp_path / "ds" / "data" / "chunk-000" / "episode_000000.parquet"
    _write_parquet(f, pa.array([[] for _ in range(10)], type=pa.list_(pa.float64())), np.zeros(10, np.int64))
    return load_lerobot(tmp_path / "ds")


@pytest.mark.parametrize("kind", ["trajectories", "npz", "robomimic", "lerobot"])
def test_zero_channels_are_refused(tmp_path: Path, kind: str) -> None:
    with pytest.raises(DataError, match="no channels"):
        _zero_channel_source(kind, tmp_path)


def test_long_raw_recordings_within_the_byte_limit_are_read() -> None:
    """A review (2026-12-24): the stored-array check first used the resampled dataset's value limit, and
    refused 2,000 recordings of 5,000 samples (280 MB) that load and resample to 2,000 x 200 x 7 fine."""
    from demospace.data.trajectories import MAX_VALUES, check_stored_size

    assert 2000 * 5000 * 7 > MAX_VALUES
    check_stored_size((2000, 5000, 7), 4, "train.npz")  # no error
    with pytest.raises(DataError, match="more than the 4 GiB"):
        check_stored_size((2000, 5000, 7 * 40), 8, "train.npz")


@pytest.mark.parametrize(("values", "what"), [
    (np.ones((3, 20, 2), dtype=bool), "booleans"),
    (np.zeros((3, 20, 2), dtype="datetime64[ns]"), "dates"),
    (np.zeros((3, 20, 2), dtype="timedelta64[ms]"), "time differences"),
    (np.full((3, 20, 2), "1.5"), "text"),
])
def test_arrays_of_what_is_not_a_measurement_are_refused(tmp_path: Path, values: np.ndarray, what: str) -> None:
    """A review (2026-12-24): NumPy cast these to floats silently (True -> 1, a date -> ns since 1970)."""
    np.savez(tmp_path / "d.npz", train=values)
    with pytest.raises(DataError, match=f"values are {what}"):
        load_npz(tmp_path / "d.npz")


def test_a_value_beyond_float32_is_named_not_called_nan(tmp_path: Path) -> None:
    values = np.random.default_rng(0).random((3, 20, 2))
    values[1, 7, 1] = 1e300
    np.savez(tmp_path / "d.npz", train=values)
    with pytest.raises(DataError, match=r"demonstration 1.*value 1e\+300 at sample 7, channel 1 is beyond float32"):
        load_npz(tmp_path / "d.npz")


def test_a_csv_number_with_an_underscore_is_not_a_number(tmp_path: Path) -> None:
    from demospace.data import load

    (tmp_path / "d.csv").write_text("a,b\n1,2\n3,1_000\n5,6\n")
    with pytest.raises(DataError, match=r"line 3, column 'b': '1_000' is not a number"):
        load(tmp_path, n_steps=10)
