"""Dataset generation and import: format, splits, resume, refusal of foreign directories, bad input."""
import json

import cv2
import numpy as np
import pytest

from probemde_core.data import dataset as ds
from probemde_core.config import split_of_seed
from probemde_core.data.datagen import generate_dataset, import_rgbd, read_depth_file
from probemde_core.errors import DatasetError, ProbeMDEError
from probemde_core.sim.scene import render_frame
from probemde_core.sim.airway import AirwayScene


@pytest.fixture(scope="module")
def generated(tmp_path_factory):
    out = tmp_path_factory.mktemp("gen") / "data"
    generate_dataset(out, n_scenes=5, views=2, seed=3, resolution=(32, 24))
    return out


def test_generated_dataset_layout_and_splits(generated):
    m = ds.read_manifest(generated)
    assert m["complete"] and m["resolution"] == [32, 24]
    assert {k: len(v) for k, v in m["splits"].items()} == {"train": 6, "val": 2, "test": 2}
    seeds = m["scene_seeds"]
    for split, ss in seeds.items():
        assert all(split_of_seed(s) == split for s in ss), "each split draws from its own seed range"
    assert not set(seeds["train"]) & set(seeds["test"])
    arrays = ds.load_split(generated, "train", resolution=(32, 24))
    assert arrays.rgb.shape == (6, 24, 32, 3) and arrays.depth.shape == (6, 24, 32)
    assert np.isfinite(arrays.depth).mean() > 0.95


def test_frames_match_a_fresh_render_of_their_scene(generated):
    f = ds.read_frame(generated / "val" / "000001.npz")
    scene = AirwayScene.from_json(f.scene_json)
    assert (scene.params["view"], f.view) == (1, 1)
    again = render_frame(scene, 32, 24)
    assert np.array_equal(again.rgb, f.rgb)
    np.testing.assert_allclose(f.intrinsics, [again.camera.fx, again.camera.fy, again.camera.cx, again.camera.cy])


def test_a_dataset_rendered_by_ray_workers_is_the_local_one_byte_for_byte(generated, tmp_path):
    pytest.importorskip("ray")
    out = tmp_path / "ray"
    generate_dataset(out, n_scenes=5, views=2, seed=3, resolution=(32, 24), engine="ray", workers=2)
    names = sorted(p.relative_to(generated) for p in generated.rglob("*.npz"))
    assert names == sorted(p.relative_to(out) for p in out.rglob("*.npz")) and len(names) == 10
    for name in names:
        assert (out / name).read_bytes() == (generated / name).read_bytes(), name
    assert ds.read_manifest(out)["splits"] == ds.read_manifest(generated)["splits"]


def test_resume_rewrites_only_missing_frames(tmp_path):
    out = tmp_path / "d"
    generate_dataset(out, 3, 1, 0, (16, 16))
    keep = out / "train" / "000000.npz"
    stamp = keep.stat().st_mtime_ns
    (out / "val" / "000000.npz").unlink()
    m = ds.read_json_manifest_raw(out)
    m["complete"] = False                                  # as an interrupted run leaves it
    ds.write_manifest(out, m)
    with pytest.raises(DatasetError, match="incomplete"):
        ds.read_manifest(out)
    generate_dataset(out, 3, 1, 0, (16, 16))
    assert keep.stat().st_mtime_ns == stamp
    assert ds.frame_is_complete(out / "val" / "000000.npz")
    assert ds.read_manifest(out)["complete"]


def test_truncated_frame_is_detected_and_regenerated(tmp_path):
    out = tmp_path / "d"
    generate_dataset(out, 1, 2, 0, (16, 16))
    bad = out / "train" / "000001.npz"
    bad.write_bytes(bad.read_bytes()[:100])
    with pytest.raises(DatasetError, match="unreadable"):
        ds.read_frame(bad)
    generate_dataset(out, 1, 2, 0, (16, 16))
    assert ds.frame_is_complete(bad)
    assert not [p for p in (out / "train").iterdir() if p.suffix == ".part"]


def test_refuses_a_directory_with_another_dataset_or_other_files(tmp_path):
    out = tmp_path / "d"
    generate_dataset(out, 1, 1, 0, (16, 16))
    with pytest.raises(DatasetError, match="different dataset"):
        generate_dataset(out, 2, 1, 0, (16, 16))
    other = tmp_path / "other"
    other.mkdir()
    (other / "notes.txt").write_text("mine")
    with pytest.raises(DatasetError, match="not empty"):
        generate_dataset(other, 1, 1, 0, (16, 16))


def test_bad_sizes_and_seed_ranges(tmp_path):
    with pytest.raises(ProbeMDEError, match="positive"):
        generate_dataset(tmp_path / "a", 0, 1, 0, (16, 16))
    with pytest.raises(ProbeMDEError, match="seed range"):
        generate_dataset(tmp_path / "b", 10, 1, 99_999, (16, 16))


def test_load_split_checks_resolution_and_presence(generated, tmp_path):
    with pytest.raises(DatasetError, match="32x24 but 64x64"):
        ds.load_split(generated, "train", resolution=(64, 64))
    with pytest.raises(DatasetError, match="no manifest"):
        ds.load_split(tmp_path, "train")
    with pytest.raises(DatasetError, match="does not exist"):
        ds.load_split(tmp_path / "missing", "train")


def _write_pairs(root, n=6, size=(20, 16)):
    rgb_dir, depth_dir = root / "rgb", root / "depth"
    rgb_dir.mkdir()
    depth_dir.mkdir()
    rng = np.random.default_rng(0)
    depths = []
    for i in range(n):
        img = rng.integers(0, 255, (size[1], size[0], 3), dtype=np.uint8)
        cv2.imwrite(str(rgb_dir / f"f{i:02d}.png"), img)
        depth = rng.uniform(0.01, 0.1, (size[1], size[0])).astype(np.float32)
        depth[0, 0] = 0.0
        depths.append(depth)
        if i % 2:
            np.save(depth_dir / f"f{i:02d}.npy", depth)
        else:
            cv2.imwrite(str(depth_dir / f"f{i:02d}.png"), np.rint(depth * 1e3).astype(np.uint16))
    return rgb_dir, depth_dir, depths


def test_import_npy_and_16bit_png_depths(tmp_path):
    rgb_dir, depth_dir, depths = _write_pairs(tmp_path)
    m = import_rgbd(rgb_dir, depth_dir, tmp_path / "out", intrinsics=[20, 20, 9.5, 7.5])
    assert sum(len(v) for v in m["splits"].values()) == 6
    assert m["splits"]["test"] == ["test/000000.npz"]     # contiguous blocks in file order
    f = ds.read_frame(tmp_path / "out" / "train" / "000001.npz")
    np.testing.assert_allclose(f.depth[1:, 1:], depths[1][1:, 1:], rtol=1e-6)
    assert np.isnan(f.depth[0, 0]), "zero depth becomes invalid"
    f0 = ds.read_frame(tmp_path / "out" / "train" / "000000.npz")
    np.testing.assert_allclose(f0.depth[1:, 1:], np.rint(depths[0][1:, 1:] * 1e3) * 1e-3, atol=1e-6)


def test_import_resizes_and_scales_intrinsics(tmp_path):
    rgb_dir, depth_dir, _ = _write_pairs(tmp_path, n=3)
    import_rgbd(rgb_dir, depth_dir, tmp_path / "out", intrinsics=[20, 20, 9.5, 7.5], resolution=(10, 8))
    f = ds.read_frame(tmp_path / "out" / "train" / "000000.npz")
    assert f.rgb.shape == (8, 10, 3)
    np.testing.assert_allclose(f.intrinsics, [10, 10, 4.5, 3.5])


def test_import_exr_depth(tmp_path):
    import OpenEXR

    depth = np.full((4, 5), 0.05, np.float32)
    depth[0, 0] = np.inf
    with OpenEXR.File({"type": OpenEXR.scanlineimage}, {"Z": depth}) as f:
        f.write(str(tmp_path / "d.exr"))
    got = read_depth_file(tmp_path / "d.exr")
    np.testing.assert_allclose(got[1:], depth[1:])
    assert np.isnan(got[0, 0])
    (tmp_path / "bad.exr").write_bytes(b"not an exr")
    with pytest.raises(DatasetError, match="EXR"):
        read_depth_file(tmp_path / "bad.exr")


def test_import_errors(tmp_path):
    with pytest.raises(DatasetError, match="does not exist"):
        import_rgbd(tmp_path / "nope", tmp_path, tmp_path / "o", fov_deg=80)
    rgb_dir, depth_dir, _ = _write_pairs(tmp_path, n=2)
    with pytest.raises(DatasetError, match="intrinsics"):
        import_rgbd(rgb_dir, depth_dir, tmp_path / "o")
    for p in depth_dir.iterdir():
        p.rename(p.with_name("other" + p.name))
    with pytest.raises(DatasetError, match="no depth file"):
        import_rgbd(rgb_dir, depth_dir, tmp_path / "o", fov_deg=80)
    bad = tmp_path / "bad.png"
    cv2.imwrite(str(bad), np.zeros((4, 4), np.uint8))
    with pytest.raises(DatasetError, match="16-bit"):
        read_depth_file(bad)
    # a depth map without one valid pixel is refused, not trained on (issue 13)
    empty = tmp_path / "empty"
    empty.mkdir()
    rgb2, depth2, _ = _write_pairs(empty, n=2)
    for p in depth2.glob("*.npy"):
        np.save(p, np.full((16, 20), np.nan, np.float32))
    with pytest.raises(DatasetError, match="f01.npy' has no valid depth"):
        import_rgbd(rgb2, depth2, tmp_path / "o2", fov_deg=80)


def test_import_refuses_implausible_depths_and_intrinsics_and_warns_of_negative_depths(tmp_path):
    rgb_dir, depth_dir, depths = _write_pairs(tmp_path, n=2)
    huge = depths[1].astype(np.float64)
    huge[3, 4] = 1e30                                   # metres: a unit mistake or garbage (issue 36)
    np.save(depth_dir / "f01.npy", huge)
    with pytest.raises(DatasetError, match=r"f01.npy' reaches 1e\+30 m, beyond the plausible 10 m"):
        import_rgbd(rgb_dir, depth_dir, tmp_path / "o", fov_deg=80)
    negative = depths[1].copy()
    negative[2:4] = -0.05
    negative[5, 5] = np.inf
    np.save(depth_dir / "f01.npy", negative)
    warnings = []
    import_rgbd(rgb_dir, depth_dir, tmp_path / "o", fov_deg=80, warn=warnings.append)
    assert warnings == ["1 of 2 depth maps hold negative depths, stored as NaN (invalid): check the depth's sign "
                        "convention"]
    stored = ds.read_frame(tmp_path / "o" / "train" / "000001.npz").depth
    assert np.isnan(stored[2:4]).all() and np.isnan(stored[5, 5]) and np.isfinite(stored[6:]).all()
    for bad, name in (([1e-300, 20, 9.5, 7.5], "fx"), ([20, 1e9, 9.5, 7.5], "fy"), ([20, 20, np.nan, 7.5], "cx")):
        with pytest.raises(DatasetError, match=f"intrinsics of the 20x16 images: camera {name} = "):
            import_rgbd(rgb_dir, depth_dir, tmp_path / "o3", intrinsics=bad)


def test_manifest_hash_changes_with_content(generated, tmp_path):
    m = ds.read_manifest(generated)
    h = ds.manifest_hash(m)
    assert h == ds.manifest_hash(json.loads(json.dumps(m)))
    m["splits"]["train"] = m["splits"]["train"][:-1]
    assert ds.manifest_hash(m) != h
