"""Point-cloud files: round-trips for every suffix, non-finite points dropped and counted, broken files refused with
the file named, and saves that fail leave the earlier file intact."""

import logging
import os

import numpy as np
import pytest
from pypcd4 import Encoding, PointCloud

from planner.errors import InputError, ProblemError
from planner.world import cloudio
from planner.world.cloudio import SUFFIXES, load_cloud, load_cloud_with_stats, save_cloud


@pytest.fixture
def points(rng) -> np.ndarray:
    return rng.uniform(-1.5, 1.5, size=(500, 3))


@pytest.mark.parametrize("suffix", SUFFIXES)
def test_round_trip(tmp_path, points, suffix):
    path = tmp_path / f"cloud{suffix}"
    save_cloud(points, path)
    loaded = load_cloud(path)
    assert loaded.shape == (500, 3) and loaded.dtype == np.float64
    if suffix in (".ply", ".pcd"):  # stored as float32
        assert np.allclose(loaded, points, rtol=0.0, atol=1e-6)
    else:
        assert np.array_equal(loaded, points)
    assert sorted(os.listdir(tmp_path)) == [path.name]  # no temporary left behind


@pytest.mark.parametrize("suffix", SUFFIXES)
def test_empty_cloud_round_trips(tmp_path, suffix):
    path = tmp_path / f"empty{suffix}"
    save_cloud(np.empty((0, 3)), path)
    assert load_cloud(path).shape == (0, 3)


def test_upper_case_suffix_and_str_path(tmp_path, points):
    path = str(tmp_path / "CLOUD.PLY")
    save_cloud(points, path)
    assert np.allclose(load_cloud(path), points, atol=1e-6)


@pytest.mark.parametrize("encoding", [Encoding.ASCII, Encoding.BINARY, Encoding.BINARY_COMPRESSED])
def test_pcd_written_by_pypcd4_reads_back(tmp_path, points, encoding):
    path = tmp_path / "cloud.pcd"
    PointCloud.from_xyz_points(points).save(path, encoding=encoding)
    assert np.allclose(load_cloud(path), points, atol=1e-6)


def test_pcd_with_extra_fields_takes_xyz(tmp_path, points, rng):
    path = tmp_path / "xyzi.pcd"
    PointCloud.from_xyzi_points(np.column_stack([points, rng.uniform(size=500)])).save(path)
    assert np.allclose(load_cloud(path), points, atol=1e-6)


def test_npz_takes_the_points_key_or_the_only_array(tmp_path, points):
    np.savez(tmp_path / "keyed.npz", colors=np.zeros((500, 3)), points=points)
    np.savez(tmp_path / "single.npz", cloud=points)
    assert np.array_equal(load_cloud(tmp_path / "keyed.npz"), points)
    assert np.array_equal(load_cloud(tmp_path / "single.npz"), points)
    np.savez(tmp_path / "ambiguous.npz", a=points, b=points)
    with pytest.raises(ProblemError, match=r"ambiguous\.npz.*'a', 'b'"):
        load_cloud(tmp_path / "ambiguous.npz")


@pytest.mark.parametrize("suffix", SUFFIXES)
def test_non_finite_points_are_dropped_and_counted(tmp_path, points, suffix, caplog):
    points = points.copy()
    points[[3, 10, 11], [0, 2, 1]] = [np.nan, np.inf, -np.inf]
    path = tmp_path / f"holes{suffix}"
    save_cloud(points, path)
    loaded, stats = load_cloud_with_stats(path)
    assert stats == {"path": str(path), "points": 497, "dropped_nonfinite": 3, "dropped_far": 0}
    keep = np.isfinite(points).all(axis=1)
    assert np.allclose(loaded, points[keep], atol=1e-6)
    with caplog.at_level(logging.INFO, logger="planner.world.cloudio"):
        load_cloud(path)
    assert "dropped 3 non-finite" in caplog.text and path.name in caplog.text


@pytest.mark.parametrize("suffix", SUFFIXES)
def test_truncated_file_raises_naming_the_file(tmp_path, points, suffix):
    path = tmp_path / f"cut{suffix}"
    save_cloud(points, path)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(ProblemError, match=f"cut\\{suffix}"):
        load_cloud(path)


@pytest.mark.parametrize("suffix", [".ply", ".pcd"])
def test_ascii_file_cut_at_a_line_end_raises(tmp_path, points, suffix):
    """A short ASCII file parses cleanly; only the header's count shows the loss."""
    path = tmp_path / f"short{suffix}"
    if suffix == ".pcd":
        PointCloud.from_xyz_points(points).save(path, encoding=Encoding.ASCII)
    else:
        header = "ply\nformat ascii 1.0\nelement vertex 500\nproperty float x\nproperty float y\nproperty float z\n"
        path.write_text(header + "end_header\n" + "".join(f"{x} {y} {z}\n" for x, y, z in points))
    lines = path.read_text().splitlines(keepends=True)
    path.write_text("".join(lines[:-100]))
    with pytest.raises(ProblemError, match=r"truncated.*500"):
        load_cloud(path)


@pytest.mark.parametrize("suffix", SUFFIXES)
def test_garbage_file_raises_naming_the_file(tmp_path, suffix):
    path = tmp_path / f"garbage{suffix}"
    path.write_bytes(b"\x00\x01not a point cloud\xff" * 7)
    with pytest.raises(ProblemError, match=f"garbage\\{suffix}"):
        load_cloud(path)


def test_unknown_suffix_lists_the_valid_ones(tmp_path, points):
    path = tmp_path / "cloud.xyz"
    path.write_text("0 0 0\n")
    for call in (lambda: load_cloud(path), lambda: save_cloud(points, path)):
        with pytest.raises(ProblemError, match=r"cloud\.xyz") as info:
            call()
        assert all(suffix in str(info.value) for suffix in SUFFIXES)


def test_missing_file_raises(tmp_path):
    with pytest.raises(ProblemError, match=r"nowhere\.ply.*does not exist"):
        load_cloud(tmp_path / "nowhere.ply")


@pytest.mark.parametrize("array", [np.zeros((10, 2)), np.zeros(30), np.zeros((10, 3, 1)), np.zeros((10, 4))])
def test_wrong_shape_raises(tmp_path, array):
    np.save(tmp_path / "bad.npy", array)
    with pytest.raises(ProblemError, match=r"bad\.npy.*shape.*\(N, 3\)"):
        load_cloud(tmp_path / "bad.npy")


def test_non_numeric_raises(tmp_path):
    np.save(tmp_path / "words.npy", np.array([["a", "b", "c"]]))
    with pytest.raises(ProblemError, match=r"words\.npy.*non-numeric"):
        load_cloud(tmp_path / "words.npy")


def test_bad_points_to_save_raise_input_error(tmp_path):
    with pytest.raises(InputError, match=r"\(N, 3\).*\(4, 2\)"):
        save_cloud(np.zeros((4, 2)), tmp_path / "bad.npy")
    with pytest.raises(InputError, match="numeric"):
        save_cloud([["a", "b", "c"]], tmp_path / "bad.npy")
    with pytest.raises(ProblemError, match="does not exist"):
        save_cloud(np.zeros((4, 3)), tmp_path / "missing" / "cloud.npy")


def _fail_midway(exc: BaseException):
    def writer(points, f):
        f.write(b"partial")
        raise exc

    return writer


@pytest.mark.parametrize("suffix", SUFFIXES)
def test_interrupted_save_keeps_the_earlier_file(tmp_path, points, suffix, monkeypatch):
    path = tmp_path / f"cloud{suffix}"
    save_cloud(points, path)
    before = path.read_bytes()
    monkeypatch.setitem(cloudio._WRITERS, suffix, _fail_midway(OSError("disk full")))
    with pytest.raises(ProblemError, match=r"disk full") as info:
        save_cloud(points[:10], path)
    assert path.name in str(info.value)
    monkeypatch.setitem(cloudio._WRITERS, suffix, _fail_midway(KeyboardInterrupt()))
    with pytest.raises(KeyboardInterrupt):
        save_cloud(points[:10], path)
    assert path.read_bytes() == before
    assert sorted(os.listdir(tmp_path)) == [path.name]


def test_new_file_gets_umask_permissions(tmp_path, points):
    umask = os.umask(0o022)
    try:
        save_cloud(points, tmp_path / "cloud.npy")
    finally:
        os.umask(umask)
    assert (tmp_path / "cloud.npy").stat().st_mode & 0o777 == 0o644
