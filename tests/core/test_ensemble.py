"""Ensemble inference: mean, population variance U, U_total and its autograd gradient w.r.t. S."""
import json

import numpy as np
import pytest
import torch

from probemde_core.model.checkpoint import save_checkpoint, write_ensemble_index
from probemde_core.model.ensemble import (ARM_TOUCH_WEIGHTS, Ensemble, arm_touch_weights, ensemble_resolution,
                                    load_rgb_only, resolve_ensemble_dir, scale_points)
from probemde_core.errors import CheckpointError
from probemde_core.model.prediction import Prediction
from probemde_core.model.sparse import DEPTH_ENCODING, sparse_map
from probemde_core.model.unet import DepthUNet

W, H = 24, 16


def _members(k=3, widths=(4, 8, 8)):
    out = []
    for i in range(k):
        torch.manual_seed(10 + i)
        out.append(DepthUNet(widths, init_log_depth=-3.0 + 0.2 * i))
    return out


def _write(tmp_path, members, resolution=(W, H), rgb_only=True):
    cfg = {"profile": "cpu", "resolution": list(resolution), "depth_encoding": DEPTH_ENCODING}
    names = []
    for i, m in enumerate(members):
        save_checkpoint(tmp_path / f"member_{i}", m, {**cfg, "seed": i})
        names.append(f"member_{i}")
    if rgb_only:
        save_checkpoint(tmp_path / "rgb_only", _members(1)[0], {**cfg, "seed": 1000})
    write_ensemble_index(tmp_path, names, "rgb_only" if rgb_only else None, {})
    return tmp_path


@pytest.fixture(scope="module")
def scene():
    rng = np.random.default_rng(0)
    rgb = (rng.random((H, W, 3)) * 255).astype(np.uint8)
    pts = np.array([[3.0, 4.0, 0.04], [20.2, 11.7, 0.07], [10, 8, 0.05]])
    return rgb, pts


def test_outputs_are_mean_population_variance_and_its_mean(tmp_path, scene):
    ens = Ensemble.load(_write(tmp_path, _members()), precision="fp32")
    assert ens.resolution == (W, H) and ens.size == 3
    p = ens.predict(*scene)
    assert isinstance(p, Prediction) and p.depth.shape == (H, W) and p.members.shape == (3, H, W)
    np.testing.assert_allclose(p.depth, p.members.mean(0), rtol=1e-5)
    np.testing.assert_allclose(p.variance, np.var(p.members.astype(np.float64), axis=0), rtol=1e-3, atol=1e-12)
    assert p.u_total == pytest.approx(float(p.variance.astype(np.float64).mean()), rel=1e-5)
    assert np.all(p.depth > 0) and p.gradient.shape == (H, W) and np.abs(p.gradient).max() > 0


def test_log_depth_uncertainty_is_the_variance_of_log_depth(tmp_path, scene):
    path = _write(tmp_path, _members())
    depth_u = Ensemble.load(path, precision="fp32").predict(*scene)
    log_u = Ensemble.load(path, precision="fp32", uncertainty="log_depth").predict(*scene)
    np.testing.assert_allclose(log_u.depth, depth_u.depth, rtol=1e-6)           # the prediction is the same
    np.testing.assert_allclose(log_u.variance, np.var(np.log(log_u.members.astype(np.float64)), axis=0),
                               rtol=1e-3, atol=1e-10)
    assert log_u.u_total == pytest.approx(float(log_u.variance.astype(np.float64).mean()), rel=1e-5)
    assert np.abs(log_u.gradient).max() > 0 and not np.allclose(log_u.gradient, depth_u.gradient)
    with pytest.raises(ValueError, match="uncertainty must be one of depth, log_depth"):
        Ensemble.load(path, uncertainty="depth_squared")


@pytest.mark.parametrize("touch_correction", [False, {"sigma_px": 3.0, "prior_touches": 0.5, "sigma_log_depth": 0.2}])
def test_gradient_equals_finite_differences_of_u_total(tmp_path, scene, touch_correction):
    """With the touch correction too: dU_total/dS is that of the corrected members."""
    members = [m.double() for m in _members()]
    ens = Ensemble(members, {"resolution": [W, H], "depth_encoding": DEPTH_ENCODING}, precision="fp32",
                   touch_correction=touch_correction)
    rgb, pts = scene
    p = ens.predict(rgb, pts)
    img, s0 = ens.inputs(rgb, pts)
    x = torch.from_numpy(img).permute(2, 0, 1)[None].double()

    def u_total(s):
        with torch.no_grad():
            d = ens.forward(x, torch.from_numpy(s)[None, None].double())
        return float(d.var(dim=0, unbiased=False).mean())

    assert u_total(s0.astype(np.float64)) == pytest.approx(p.u_total, rel=1e-9)
    s0 = s0.astype(np.float64)
    flat = np.argsort(np.abs(p.gradient).ravel())[::-1]
    pixels = list(flat[:3]) + [np.ravel_multi_index((4, 3), (H, W)), np.ravel_multi_index((8, 10), (H, W))]
    eps = 1e-5
    for f in pixels:
        v, u = np.unravel_index(f, (H, W))
        sp, sm = s0.copy(), s0.copy()
        sp[v, u] += eps
        sm[v, u] -= eps
        fd = (u_total(sp) - u_total(sm)) / (2 * eps)
        assert p.gradient[v, u] == pytest.approx(fd, rel=1e-3, abs=1e-6 * float(np.abs(p.gradient).max()))


def test_predict_batch_agrees_with_one_prediction_at_a_time_and_with_each_member_run_alone(tmp_path, scene):
    members = _members()
    d = _write(tmp_path, members)
    ens = Ensemble.load(d, precision="fp32")
    rgb, pts = scene
    ref = ens.predict(rgb, pts)
    img, s = (torch.from_numpy(a) for a in ens.inputs(rgb, pts))
    with torch.no_grad():                              # each member by hand: its log depth, exponentiated
        alone = np.stack([np.exp(m.eval()(img.permute(2, 0, 1)[None], s[None, None])[0, 0].numpy())
                          for m in members])
    np.testing.assert_allclose(ref.members, alone, rtol=1e-5)
    batch = ens.predict_batch([rgb, rgb], [pts, np.zeros((0, 3))])
    np.testing.assert_allclose(batch[0].gradient, ref.gradient, rtol=1e-3, atol=1e-4 * np.abs(ref.gradient).max())
    np.testing.assert_allclose(batch[1].depth, ens.predict(rgb, []).depth, rtol=1e-5)


def test_large_images_run_channels_last_on_a_cpu_with_the_same_outputs(tmp_path):
    from probemde_core.model.ensemble import CHANNELS_LAST_FROM_PX
    size = CHANNELS_LAST_FROM_PX
    d = _write(tmp_path, _members(2), resolution=(size, size), rgb_only=False)
    auto, plain = Ensemble.load(d, precision="fp32"), Ensemble.load(d, precision="fp32", channels_last=False)
    assert auto.channels_last and not plain.channels_last
    assert auto.members[0].enc1.weight.is_contiguous(memory_format=torch.channels_last)
    assert not Ensemble.load(_write(tmp_path / "small", _members(2), rgb_only=False)).channels_last   # 24x16
    rng = np.random.default_rng(1)
    rgb = (rng.random((size, size, 3)) * 255).astype(np.uint8)
    pts = np.array([[30.0, 40.0, 0.04], [200.2, 110.7, 0.07]])
    a, b = auto.predict(rgb, pts), plain.predict(rgb, pts)
    np.testing.assert_allclose(a.depth, b.depth, rtol=1e-5)
    np.testing.assert_allclose(a.gradient, b.gradient, rtol=1e-3, atol=1e-4 * np.abs(b.gradient).max())


def test_images_of_another_size_are_resized_and_points_scaled(tmp_path, scene):
    ens = Ensemble.load(_write(tmp_path, _members()), precision="fp32")
    rgb, pts = scene
    big = np.repeat(np.repeat(rgb, 2, axis=0), 2, axis=1)            # 2x: area-resizing returns rgb
    big_pts = pts.copy()
    big_pts[:, :2] = (pts[:, :2] + 0.5) * 2 - 0.5
    np.testing.assert_allclose(scale_points(big_pts, (2 * W, 2 * H), (W, H)), pts, atol=1e-9)
    a, b = ens.predict(big, big_pts), ens.predict(rgb, pts)
    assert a.depth.shape == (H, W)
    np.testing.assert_allclose(a.depth, b.depth, rtol=1e-5)
    np.testing.assert_array_equal(ens.inputs(big, big_pts)[1], sparse_map(pts, W, H, ens.encoding))
    with pytest.raises(ValueError, match="outside"):
        ens.predict(rgb, [[W + 3, 0, 0.05]])
    with pytest.raises(ValueError, match=r"\(H, W, 3\)"):
        ens.predict(rgb[..., 0], pts)


@pytest.mark.filterwarnings("ignore:bf16 was asked for")     # slow without native bf16, still right
def test_bf16_precision_runs_close_to_fp32(tmp_path, scene):
    d = _write(tmp_path, _members())
    a = Ensemble.load(d, precision="fp32").predict(*scene)
    b = Ensemble.load(d, precision="bf16").predict(*scene)
    np.testing.assert_allclose(b.depth, a.depth, rtol=2e-2)
    assert np.corrcoef(a.gradient.ravel(), b.gradient.ravel())[0, 1] > 0.95
    with pytest.raises(ValueError, match="precision"):
        Ensemble.load(d, precision="fp8")


def test_rgb_only_model(tmp_path, scene):
    d = _write(tmp_path, _members())
    m = load_rgb_only(d)
    depth = m.predict_depth(scene[0])
    assert depth.shape == (H, W) and depth.dtype == np.float32 and np.all(depth > 0)
    d2 = _write(tmp_path / "noro", _members(), rgb_only=False) if (tmp_path / "noro").mkdir() is None else None
    with pytest.raises(CheckpointError, match="no RGB-only model"):
        load_rgb_only(d2)


def test_ensemble_resolution_is_width_by_height(tmp_path):
    assert ensemble_resolution(_write(tmp_path, _members(1), rgb_only=False)) == (W, H)
    (tmp_path / "empty").mkdir()
    with pytest.raises(CheckpointError, match="not a ProbeMDE ensemble"):
        ensemble_resolution(tmp_path / "empty")


def test_missing_default_and_mismatched_members_raise_clear_errors(tmp_path, monkeypatch):
    monkeypatch.setenv("PROBEMDE_WEIGHTS", str(tmp_path / "absent"))
    with pytest.raises(CheckpointError, match="no default ensemble is installed.*probemde train"):
        Ensemble.load()
    with pytest.raises(CheckpointError, match="no default ensemble"):
        load_rgb_only()
    d = _write(tmp_path / "ok", _members()) if (tmp_path / "ok").mkdir() is None else None
    monkeypatch.setenv("PROBEMDE_WEIGHTS", str(d))
    assert Ensemble.load().size == 3
    assert arm_touch_weights() == str(d)              # the user's choice wins for arm touches too
    monkeypatch.delenv("PROBEMDE_WEIGHTS")
    assert arm_touch_weights() == ARM_TOUCH_WEIGHTS == "standard_noise"
    # a member of another resolution does not belong to this ensemble
    save_checkpoint(d / "member_2", _members(1)[0], {"resolution": [32, 32], "depth_encoding": DEPTH_ENCODING})
    with pytest.raises(CheckpointError, match="member_2.json.*resolution"):
        Ensemble.load(d)


def test_heteroscedastic_members_add_their_variance_and_the_index_scale_multiplies_u(tmp_path, scene):
    members = []
    for i in range(3):
        torch.manual_seed(20 + i)
        members.append(DepthUNet((4, 8, 8), init_log_depth=-3.0 + 0.2 * i, log_variance_head=True))
    path = _write(tmp_path, members)
    raw = Ensemble.load(path, precision="fp32")
    assert raw.heteroscedastic and raw.variance_scale == 1.0
    p = raw.predict(*scene)
    members64 = p.members.astype(np.float64)
    np.testing.assert_allclose(p.epistemic_variance, np.var(members64, axis=0), rtol=1e-3, atol=1e-12)
    rgb, s = (torch.from_numpy(a) for a in raw.inputs(*scene))
    with torch.no_grad():
        log_var = torch.stack([m(rgb.permute(2, 0, 1)[None], s[None, None], with_log_variance=True)[1][0, 0]
                               for m in members]).double().numpy()
    np.testing.assert_allclose(p.aleatoric_variance, np.mean(np.exp(log_var) * members64 ** 2, axis=0), rtol=1e-4)
    np.testing.assert_allclose(p.variance, p.epistemic_variance + p.aleatoric_variance, rtol=1e-5)
    assert p.u_total == pytest.approx(float(p.variance.astype(np.float64).mean()), rel=1e-5)
    assert np.abs(p.gradient).max() > 0
    index = json.loads((path / "ensemble.json").read_text())
    (path / "ensemble.json").write_text(json.dumps({**index, "variance_scale": 2.5}))
    scaled = Ensemble.load(path, precision="fp32").predict(*scene)
    np.testing.assert_allclose(scaled.variance, 2.5 * p.variance, rtol=1e-5)
    np.testing.assert_allclose(scaled.depth, p.depth, rtol=1e-6)
    assert Ensemble.load(path, precision="fp32", variance_scale=1.0).predict(*scene).u_total == pytest.approx(p.u_total)
    (path / "ensemble.json").write_text(json.dumps({**index, "variance_scale": {"touches": [0, 2], "scale": [3, 1]}}))
    table = Ensemble.load(path, precision="fp32")
    no_touch = table.predict(scene[0], np.zeros((0, 3)))
    raw_no_touch = raw.predict(scene[0], np.zeros((0, 3)))
    np.testing.assert_allclose(no_touch.variance, 3 * raw_no_touch.variance, rtol=1e-5)   # 0 touches: x3
    np.testing.assert_allclose(table.predict(*scene).variance, p.variance, rtol=1e-5)      # 3 touches: x1
    (path / "ensemble.json").write_text(json.dumps({**index, "variance_scale": -1}))
    with pytest.raises(CheckpointError, match="variance_scale"):
        Ensemble.load(path)


def test_paper_ensemble_has_no_aleatoric_part(tmp_path, scene):
    p = Ensemble.load(_write(tmp_path, _members()), precision="fp32").predict(*scene)
    assert not p.aleatoric_variance.any()
    np.testing.assert_array_equal(p.variance, p.epistemic_variance)


def test_shipped_ensembles_load_by_name():
    default = Ensemble.load()
    assert default.resolution == (128, 128) and default.heteroscedastic and default.size == 3
    assert resolve_ensemble_dir("default") == resolve_ensemble_dir(None) == resolve_ensemble_dir("standard")
    assert load_rgb_only().resolution == (128, 128)
    paper = Ensemble.load("cpu_si")
    assert paper.size == 3 and not paper.heteroscedastic and paper.variance_scale == 1.0
    assert load_rgb_only("cpu_si").resolution == paper.resolution == Ensemble.load("cpu").resolution == (64, 64)
    noisy = Ensemble.load("noise_aware")
    assert noisy.heteroscedastic and isinstance(noisy.variance_scale, dict) and noisy.resolution == paper.resolution
    arm = Ensemble.load(ARM_TOUCH_WEIGHTS)            # the default fine-tuned on the arm's touch noise
    assert arm.resolution == default.resolution and arm.heteroscedastic and isinstance(arm.variance_scale, dict)
    assert load_rgb_only(ARM_TOUCH_WEIGHTS).resolution == (128, 128)
    # read from the files without loading the networks (the session sizes its camera with it)
    assert [ensemble_resolution(n) for n in (None, "cpu", ARM_TOUCH_WEIGHTS)] == [(128, 128), (64, 64), (128, 128)]
    with pytest.raises(CheckpointError, match="does not exist"):
        Ensemble.load("cpu_nothing")
