"""Training touches where the arms reach (training.reach, sparse.reach_indices): the masks are the arms' reach in
each frame's camera and ground truth, kept and reused per run, and a share of the sparse sets is drawn inside them
while the paper's draws are untouched when that share is 0."""
from dataclasses import replace

import numpy as np
import pytest

from probemde_core.model import sparse
from probemde_core.arm.workspace import reachability_mask
from probemde_core.data.datagen import generate_dataset
from probemde_core.data.dataset import SplitArrays
from probemde_core.errors import ProbeMDEError
from probemde_core.sim.airway import AirwayScene
from probemde_core.training import SparseBank, settings_from_profile, train
from probemde_core.training import reach

RES = 32
DENSITY = {"random_points": [1, 20], "cluster_count": [1, 2], "cluster_points": [2, 6],
           "cluster_sigma_frac": [0.05, 0.1], "pixel_probability": [0.005, 0.03]}


@pytest.fixture(scope="module")
def frames() -> SplitArrays:
    """Three rendered training-range airway frames at 32x32 (the arms reach part of each)."""
    rendered = [AirwayScene.from_seed(seed).render(RES, RES) for seed in (3, 4, 5)]
    cams = [f.camera for f in rendered]
    return SplitArrays(np.stack([f.rgb for f in rendered]), np.stack([f.depth for f in rendered]),
                       np.array([[c.fx, c.fy, c.cx, c.cy] for c in cams]), np.array([3, 4, 5]))


@pytest.fixture(scope="module")
def masks(frames) -> np.ndarray:
    return reach.reach_masks(frames)


def test_the_masks_are_the_arms_reach_in_each_frames_camera_and_depth(frames, masks):
    for i, seed in enumerate((3, 4, 5)):
        camera = AirwayScene.from_seed(seed).camera(RES, RES)
        np.testing.assert_array_equal(masks[i], reachability_mask(camera, frames.depth[i], body=False))
    share = masks.mean()
    assert 0.05 < share < 0.8                     # part of the image, not none and not all


def test_a_share_of_the_sets_is_drawn_inside_the_masks_and_none_when_the_share_is_0(frames, masks):
    flat = masks.reshape(len(masks), -1)

    def inside(bank: SparseBank) -> list[bool]:
        return [bool(flat[sid // bank.n_sets][bank.indices[bank.offsets[sid]:bank.offsets[sid + 1]]].all())
                for sid in range(len(bank)) if bank.offsets[sid + 1] > bank.offsets[sid]]

    every = SparseBank(frames.depth, 12, 1, {**DENSITY, "reach_probability": 1.0}, 5, reach_masks=masks)
    assert len(inside(every)) == 3 * 11 and all(inside(every))
    half = inside(SparseBank(frames.depth, 12, 1, {**DENSITY, "reach_probability": 0.5}, 5, reach_masks=masks))
    assert 5 < sum(half) < len(half) - 5          # some inside (all of a random set inside is rare otherwise)
    paper = SparseBank(frames.depth, 12, 1, DENSITY, 5)
    for other in (SparseBank(frames.depth, 12, 1, DENSITY, 5, reach_masks=masks),
                  SparseBank(frames.depth, 12, 1, {**DENSITY, "reach_probability": 0.0}, 5, reach_masks=masks),
                  SparseBank(frames.depth, 12, 1, {**DENSITY, "reach_probability": 1.0}, 5,
                             reach_masks=np.zeros_like(masks))):             # nothing reachable: the paper's sets
        assert np.array_equal(other.indices.numpy(), paper.indices.numpy())
        assert np.array_equal(other.offsets, paper.offsets)


def test_reach_indices_are_distinct_valid_pixels_inside_the_mask():
    d = np.full((8, 10), 0.02, np.float32)
    d[0, :] = np.nan
    mask = np.zeros((8, 10), bool)
    mask[:3, :4] = True                            # 8 of its 12 pixels are valid
    flat = sparse.reach_indices(d, mask, 50, np.random.default_rng(0))
    assert sorted(flat.tolist()) == [v * 10 + u for v in (1, 2) for u in range(4)]
    assert len(sparse.reach_indices(d, mask, 3, np.random.default_rng(0))) == 3


def test_the_masks_are_kept_per_run_and_recomputed_for_other_frames(frames, masks, tmp_path, monkeypatch):
    path = tmp_path / "reach_masks_train.npz"
    np.testing.assert_array_equal(reach.cached_reach_masks(frames, path), masks)
    assert path.exists()

    def no_recompute(*_a, **_k):
        raise AssertionError("the kept masks should have been read")
    with monkeypatch.context() as m:
        m.setattr(reach, "reach_masks", no_recompute)
        np.testing.assert_array_equal(reach.cached_reach_masks(frames, path), masks)
    flipped = SplitArrays(frames.rgb[::-1].copy(), frames.depth[::-1].copy(), frames.intrinsics[::-1].copy(),
                          frames.seeds[::-1].copy())
    np.testing.assert_array_equal(reach.cached_reach_masks(flipped, path), masks[::-1])


def test_the_share_is_a_setting_in_0_to_1():
    s = settings_from_profile("cpu", reach_probability=0.3)
    assert s.density["reach_probability"] == 0.3 and s.density["random_points"]       # merged into the density
    assert "reach_probability" not in settings_from_profile("cpu").density
    with pytest.raises(ProbeMDEError, match=r"must be in \[0, 1\]"):
        settings_from_profile("cpu", reach_probability=1.5)


def test_a_run_with_reach_touches_keeps_its_masks_beside_the_ensemble(tmp_path):
    data = tmp_path / "data"
    generate_dataset(data, n_scenes=4, views=1, seed=0, resolution=(RES, RES))      # 2 train frames, 1 val
    settings = replace(settings_from_profile("cpu", reach_probability=0.5), resolution=(RES, RES),
                       widths=[4, 8, 8], epochs=1, batch_size=4, members=1, sets_per_image=3,
                       val_sets_per_image=2, rgb_only=False, calibrate=False, heteroscedastic=False,
                       precision="fp32", device="cpu", touch_noise={})
    lines = []
    train(data, tmp_path / "ens", settings, log=lines.append)
    kept = np.load(tmp_path / "ens" / "reach_masks_train.npz")["masks"]
    assert kept.shape == (2, RES, RES) and kept.any()
    assert any("50 % of the sparse sets drawn where the arms reach" in line for line in lines)
