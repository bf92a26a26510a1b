"""Training: members + RGB-only, best-validation weights, resume, errors, and torchrun/DDP equivalence.

`probemde train` (the CLI) is tested in tests/cli/test_cli_train.py."""
import json
import os
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from probemde_core.data import dataset as ds
from probemde_core.model.checkpoint import load_tensors
from probemde_core.model.ensemble import Ensemble, load_rgb_only
from probemde_core.errors import CheckpointError, DatasetError, ProbeMDEError
from probemde_core.precision import resolve_precision
from probemde_core.training import PROFILES, TrainSettings, settings_from_profile, train

RES = 32
DENSITY = {"random_points": [1, 20], "cluster_count": [1, 2], "cluster_points": [2, 6],
           "cluster_sigma_frac": [0.05, 0.1], "pixel_probability": [0.005, 0.03]}


def make_dataset(root: Path, n_train=8, n_val=3, res=RES, complete=True) -> Path:
    """Synthetic RGB-D frames: a bright near wall and a dark far lumen, some invalid pixels."""
    m = ds.new_manifest("synthetic-test", (res, res))
    yy, xx = np.mgrid[0:res, 0:res]
    for split, n, base in (("train", n_train, 0), ("val", n_val, 100)):
        for i in range(n):
            g = np.random.default_rng(base + i)
            cx, cy = g.uniform(0.3, 0.7, 2) * res
            r2 = ((xx - cx) ** 2 + (yy - cy) ** 2) / (0.3 * res) ** 2
            depth = (0.01 + 0.08 * np.exp(-r2)).astype(np.float32)
            depth[0, :3] = np.nan
            shade = np.clip((0.012 / np.nan_to_num(depth, nan=0.09)) ** 2, 0, 1)
            rgb = np.stack([shade, 0.6 * shade, 0.5 * shade], -1) + g.normal(0, 0.02, (res, res, 3))
            rec = ds.FrameRecord((np.clip(rgb, 0, 1) * 255).astype(np.uint8), depth, np.array([20.0, 20.0, 15.5, 15.5]))
            name = ds.frame_name(split, i)
            ds.write_frame(root / name, rec)
            m["splits"][split].append(name)
    m["complete"] = complete
    ds.write_manifest(root, m)
    return root


def tiny_settings(**kw) -> TrainSettings:
    s = TrainSettings(profile="cpu", resolution=(RES, RES), widths=[4, 8, 8], epochs=2, batch_size=4, members=2,
                      sets_per_image=3, empty_sets=1, val_sets_per_image=2, density=DENSITY, precision="fp32",
                      seed=7, device="cpu")
    return replace(s, **kw)


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    return make_dataset(tmp_path_factory.mktemp("data"))


def _weights(out: Path, name: str) -> dict:
    return load_tensors(out / f"{name}.safetensors")


def _quiet(_msg):
    pass


def test_trains_members_and_rgb_only_keeping_best_validation_weights(data, tmp_path):
    out = tmp_path / "ens"
    result = train(data, out, tiny_settings(), log=_quiet)
    names = [m["model"] for m in result["models"]]
    assert names == ["member_0", "member_1", "rgb_only"]
    for m in result["models"]:
        vals = [h["val_loss"] for h in m["history"]]
        assert len(vals) == 2 and all(np.isfinite(vals))
        assert m["best_val_loss"] == min(vals) and m["history"][m["best_epoch"] - 1]["val_loss"] == min(vals)
        cfg = json.loads((out / f"{m['model']}.json").read_text())
        assert cfg["val_loss"] == m["best_val_loss"] and cfg["epoch"] == m["best_epoch"]
        assert cfg["data_manifest_hash"] == ds.manifest_hash(ds.read_manifest(data))
        assert cfg["resolution"] == [RES, RES] and cfg["depth_encoding"]["unobserved"] == -1.0
        assert cfg["precision_used"] == resolve_precision(tiny_settings().precision, "cpu")   # what 'auto' became
    cfgs = [json.loads((out / f"member_{k}.json").read_text()) for k in (0, 1)]
    assert [c["seed"] for c in cfgs] == [7, 8]
    w0, w1 = _weights(out, "member_0"), _weights(out, "member_1")
    assert not torch.equal(w0["enc1.weight"], w1["enc1.weight"])      # different initialisations
    log = json.loads((out / "training_log.json").read_text())
    assert [len(m["history"]) for m in log["models"]] == [2, 2, 2]
    ens = Ensemble.load(out)
    rgb = ds.read_frame(data / "val/000000.npz").rgb
    p = ens.predict(rgb, [[5, 5, 0.05]])
    assert p.depth.shape == (RES, RES) and p.u_total > 0
    assert load_rgb_only(out).predict_depth(rgb).shape == (RES, RES)
    # the same command again finds everything done and changes nothing
    again = train(data, out, tiny_settings(), log=_quiet)
    assert [m["epochs"] for m in again["models"]] == [2, 2, 2]
    torch.testing.assert_close(_weights(out, "member_0"), w0, rtol=0, atol=0)


class _Interrupt:
    """A progress bar that raises KeyboardInterrupt after ``after`` batches (an interrupted run)."""

    count = 0

    def __init__(self, after):
        self.after = after

    def __call__(self, total=None, desc="", unit=""):
        return self

    def update(self, n):
        _Interrupt.count += n
        if _Interrupt.count >= self.after:
            raise KeyboardInterrupt

    def set_postfix(self, **kw):
        pass

    def close(self):
        pass


def test_interrupted_run_resumes_to_identical_weights(data, tmp_path):
    s = tiny_settings(members=1, rgb_only=False, epochs=3)
    straight = tmp_path / "straight"
    train(data, straight, s, log=_quiet)
    resumed = tmp_path / "resumed"
    batches_per_epoch = 8 * 3 // 4
    _Interrupt.count = 0
    with pytest.raises(KeyboardInterrupt):
        train(data, resumed, s, progress=_Interrupt(batches_per_epoch + 2), log=_quiet)   # dies in epoch 2
    state = json.loads((resumed / "resume" / "member_0.json").read_text())
    assert state["epoch"] == 1 and not (resumed / "member_0.safetensors").exists()
    msgs = []
    train(data, resumed, s, log=msgs.append)
    assert any("resuming after epoch 1" in m for m in msgs)
    torch.testing.assert_close(_weights(resumed, "member_0"), _weights(straight, "member_0"), rtol=0, atol=0)
    # only the newest state tensors are kept
    assert len(list((resumed / "resume").glob("member_0.e*.safetensors"))) == 1


def test_a_run_killed_within_an_epoch_resumes_there_to_identical_weights(data, tmp_path):
    s = tiny_settings(members=1, rgb_only=False, epochs=2)
    straight = train(data, tmp_path / "straight", s, log=_quiet)
    resumed = tmp_path / "resumed"
    every_batch = replace(s, save_every_s=1e-9)          # a state after every batch (default: every 600 s)
    batches_per_epoch = 8 * 3 // 4
    _Interrupt.count = 0
    with pytest.raises(KeyboardInterrupt):               # dies at the 4th batch of epoch 2, before its state
        train(data, resumed, every_batch, progress=_Interrupt(batches_per_epoch + 4), log=_quiet)
    state = json.loads((resumed / "resume" / "member_0.json").read_text())
    assert (state["epoch"], state["batches"]) == (1, 3) and state["partial"]["samples"] == 3 * 4
    msgs = []
    again = train(data, resumed, every_batch, log=msgs.append)
    assert any("resuming in epoch 2 after batch 3" in m for m in msgs)
    assert any("epoch 2/2: state saved after batch 5/6" in m for m in msgs)   # said in the log
    torch.testing.assert_close(_weights(resumed, "member_0"), _weights(tmp_path / "straight", "member_0"),
                               rtol=0, atol=0)
    losses = [[h["train_loss"] for h in r["models"][0]["history"]] for r in (straight, again)]
    assert losses[0] == losses[1]                        # epoch 2's loss includes the batches before the kill
    assert [p.name for p in (resumed / "resume").glob("member_0.*.safetensors")] == ["member_0.e2.safetensors"]


def test_models_trained_apart_then_joined_equal_one_run(data, tmp_path):
    s = tiny_settings(members=2, rgb_only=False, epochs=1)
    straight = tmp_path / "straight"
    train(data, straight, s, log=_quiet)
    apart = tmp_path / "apart"
    msgs = []
    part = train(data, apart, replace(s, only=("member_1",)), log=msgs.append)
    assert part["partial"] and [m["model"] for m in part["models"]] == ["member_1"]
    assert not (apart / "ensemble.json").exists() and not (apart / "member_0.safetensors").exists()
    assert any("without --models" in m for m in msgs)
    whole = train(data, apart, s, log=_quiet)                     # trains member_0, finds member_1 done
    assert not whole.get("partial") and (apart / "ensemble.json").is_file()
    for name in ("member_0", "member_1"):
        torch.testing.assert_close(_weights(apart, name), _weights(straight, name), rtol=0, atol=0)
    with pytest.raises(ProbeMDEError, match="member_5 not among this run's models"):
        train(data, apart, replace(s, only=("member_5",)), log=_quiet)


def test_models_trained_as_ray_tasks_equal_one_run(data, tmp_path):
    pytest.importorskip("ray")
    from probemde_core.training import train_on_engine

    s = tiny_settings(members=2, rgb_only=True, epochs=1, threads=1)
    straight = tmp_path / "straight"
    train(data, straight, s, log=_quiet)
    on_ray = tmp_path / "ray"
    said = []
    result = train_on_engine(data, on_ray, s, engine="ray", workers=2, log=said.append)
    assert not result.get("partial") and (on_ray / "ensemble.json").is_file()
    assert sorted(line for line in said if line.endswith(": trained")) == [
        "member_0: trained", "member_1: trained", "rgb_only: trained"]
    for name in ("member_0", "member_1", "rgb_only"):          # each trained in its own Ray worker
        torch.testing.assert_close(_weights(on_ray, name), _weights(straight, name), rtol=0, atol=0)


def test_channels_last_training_equals_contiguous_up_to_rounding(data, tmp_path):
    s = tiny_settings(members=1, rgb_only=False, epochs=1)
    fast = train(data, tmp_path / "cl", s, log=_quiet)
    plain = train(data, tmp_path / "plain", replace(s, channels_last=False), log=_quiet)
    assert fast["models"][0]["best_val_loss"] == pytest.approx(plain["models"][0]["best_val_loss"], rel=1e-5)
    torch.testing.assert_close(_weights(tmp_path / "cl", "member_0"), _weights(tmp_path / "plain", "member_0"),
                               rtol=0, atol=1e-6)


def test_resume_with_other_settings_is_refused(data, tmp_path):
    s = tiny_settings(members=1, rgb_only=False, epochs=1)
    train(data, tmp_path, s, log=_quiet)
    with pytest.raises(CheckpointError, match="other settings.*lr"):
        train(data, tmp_path, replace(s, lr=1e-3, epochs=2), log=_quiet)


def test_dataset_errors(data, tmp_path):
    with pytest.raises(DatasetError, match="does not exist"):
        train(tmp_path / "nothing", tmp_path / "o", tiny_settings(), log=_quiet)
    with pytest.raises(DatasetError, match="32x32 but 64x64"):
        train(data, tmp_path / "o", tiny_settings(resolution=(64, 64)), log=_quiet)
    partial = make_dataset(tmp_path / "partial", 2, 1, complete=False)
    with pytest.raises(DatasetError, match="incomplete"):
        train(partial, tmp_path / "o", tiny_settings(), log=_quiet)


def test_profiles_load_and_overrides_apply():
    cpu, paper = settings_from_profile("cpu"), settings_from_profile("paper", epochs=3)
    assert paper.resolution == (512, 512) and paper.widths == [64, 128, 256] and paper.epochs == 3
    assert cpu.lr == paper.lr == 3e-4 and cpu.members == paper.members == 3
    assert cpu.sets_per_image == paper.sets_per_image == 10
    with pytest.raises(ProbeMDEError, match="unknown profile"):
        settings_from_profile("gpu")


DDP_SCRIPT = """
import sys, json
from dataclasses import replace
sys.path.insert(0, {tests!r})
from test_training import tiny_settings
from probemde_core.training import train
train({data!r}, {out!r}, tiny_settings(members=1, rgb_only=False, batch_size=3), log=lambda m: None)
"""


def test_torchrun_two_processes_match_the_single_process_run(data, tmp_path):
    single = tmp_path / "single"
    # batch 3 over 2 ranks: shards of 2 and 1 images, so the loss weighting across ranks matters
    train(data, single, tiny_settings(members=1, rgb_only=False, batch_size=3), log=_quiet)
    script = tmp_path / "ddp_train.py"
    script.write_text(DDP_SCRIPT.format(tests=str(Path(__file__).parent), data=str(data), out=str(tmp_path / "ddp")))
    torchrun = Path(sys.executable).parent / "torchrun"
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PROBEMDE_NO_PROGRESS": "1"}
    proc = subprocess.run([str(torchrun), "--standalone", "--nproc_per_node", "2", str(script)],
                          capture_output=True, text=True, timeout=240, env=env)
    assert proc.returncode == 0, proc.stderr[-3000:]
    log = json.loads((tmp_path / "ddp" / "training_log.json").read_text())
    assert log["world_size"] == 2
    # each rank trained on its own shard: together they saw every sample once per epoch
    assert [h["samples"] for h in log["models"][0]["history"]] == [8 * 3, 8 * 3]
    ref = json.loads((single / "training_log.json").read_text())
    np.testing.assert_allclose([h["train_loss"] for h in log["models"][0]["history"]],
                               [h["train_loss"] for h in ref["models"][0]["history"]], rtol=1e-4)
    a, b = _weights(tmp_path / "ddp", "member_0"), _weights(single, "member_0")
    for k in b:
        torch.testing.assert_close(a[k], b[k], rtol=1e-3, atol=1e-5)


def test_depth_stretch_scales_ground_truth_and_touches_together(data):
    from probemde_core.training import SparseBank, _to_split, load_training_data
    from probemde_core.model.sparse import depth_encoding
    tr, _, _ = load_training_data(data, tiny_settings())
    plain = _to_split(tr, SparseBank(tr.depth, 3, 1, DENSITY, 5), depth_encoding("linear"))
    bank = SparseBank(tr.depth, 3, 1, DENSITY, 5, stretch={"probability": 1.0, "range": [2.0, 2.0]})
    stretched = _to_split(tr, bank, depth_encoding("linear"))
    ids = np.arange(len(bank))
    _, s0, g0 = plain.batch(ids, torch.device("cpu"))
    _, s1, g1 = stretched.batch(ids, torch.device("cpu"))
    nonempty = torch.from_numpy(np.diff(bank.offsets) > 0)
    torch.testing.assert_close(g1[nonempty], 2 * g0[nonempty], equal_nan=True)
    torch.testing.assert_close(g1[~nonempty], g0[~nonempty], equal_nan=True)
    touched = s0 > -1
    assert touched.any() and torch.equal(touched, s1 > -1)
    torch.testing.assert_close(s1[touched], 2 * s0[touched])
    hb = SparseBank(tr.depth, 3, 1, DENSITY, 5, stretch={"probability": 0.5, "range": [0.5, 2.0]})
    half = hb.factors
    assert np.all(half[np.diff(hb.offsets) == 0] == 1.0)  # empty sets are never stretched
    assert 0 < (half == 1.0).sum() < len(half) and half.min() >= 0.5 and half.max() <= 2.0


def test_heteroscedastic_members_learn_a_variance_head_and_a_calibrated_scale(data, tmp_path):
    out = tmp_path / "het"
    noise = {"bias_m": 0.0002, "std_m": 0.0005, "slip_probability": 0.05, "slip_std_m": 0.003}   # noisy touches too
    train(data, out, tiny_settings(heteroscedastic=True, calibrate=True, touch_noise=noise), log=_quiet)
    members = [json.loads((out / f"member_{k}.json").read_text()) for k in (0, 1)]
    assert all(c["architecture"]["log_variance_head"] for c in members)
    assert "log_variance_head" not in json.loads((out / "rgb_only.json").read_text())["architecture"]
    index = json.loads((out / "ensemble.json").read_text())
    table = index["variance_scale"]
    assert table["touches"] == [0, 5, 10, 15, 20, 25] and all(v > 0 for v in table["scale"])
    assert "touch noise" in index["variance_scale_fitted_on"]
    for n in ("0", "25"):
        unc = index["val_metrics"]["uncertainty"][n]
        assert 0 <= unc["coverage_68"] <= unc["coverage_95"] <= 1
    ens = Ensemble.load(out)
    assert ens.heteroscedastic and ens.variance_scale == table
    p = ens.predict(ds.read_frame(data / "val/000000.npz").rgb, [[5, 5, 0.05]])
    assert np.all(p.aleatoric_variance > 0)
    np.testing.assert_allclose(p.variance, p.epistemic_variance + p.aleatoric_variance, rtol=1e-5)
    # heads on a trained ensemble: its members' weights and depths stay exactly as they were
    paper = tmp_path / "paper"
    train(data, paper, tiny_settings(epochs=1), log=_quiet)
    heads = tmp_path / "heads"
    train(data, heads, tiny_settings(epochs=1, heteroscedastic=True, calibrate=True, heads_on=str(paper)), log=_quiet)
    before, after = _weights(paper, "member_0"), _weights(heads, "member_0")
    assert set(after) - set(before) == {"log_variance_hidden.weight", "log_variance_hidden.bias",
                                        "log_variance.weight", "log_variance.bias"}
    for k, v in before.items():
        torch.testing.assert_close(after[k], v, rtol=0, atol=0)
    rgb = ds.read_frame(data / "val/000000.npz").rgb
    d0 = Ensemble.load(paper, precision="fp32").predict(rgb, [[5, 5, 0.05]]).depth
    d1 = Ensemble.load(heads, precision="fp32").predict(rgb, [[5, 5, 0.05]]).depth
    np.testing.assert_array_equal(d0, d1)
    assert (heads / "rgb_only.json").is_file()
    with pytest.raises(ProbeMDEError, match="no heteroscedastic"):
        settings_from_profile("cpu_si", heads_on=str(paper))
    # the context form of the head, on the same frozen members: recorded, and the depths still untouched
    ctx = tmp_path / "ctx"
    train(data, ctx, tiny_settings(epochs=1, heteroscedastic=True, variance_head="context", heads_on=str(paper)),
          log=_quiet)
    assert json.loads((ctx / "member_0.json").read_text())["architecture"]["log_variance_context"]
    assert {"log_variance_hidden2.weight", "log_variance_hidden2.bias"} <= set(_weights(ctx, "member_0"))
    np.testing.assert_array_equal(Ensemble.load(ctx, precision="fp32").predict(rgb, [[5, 5, 0.05]]).depth, d0)
    # members that already have a local head get a context one in its place (the noise-aware members did)
    recontext = tmp_path / "recontext"
    train(data, recontext, tiny_settings(epochs=1, heteroscedastic=True, variance_head="context", heads_on=str(heads)),
          log=_quiet)
    assert json.loads((recontext / "member_0.json").read_text())["architecture"]["log_variance_context"]
    np.testing.assert_array_equal(Ensemble.load(recontext, precision="fp32").predict(rgb, [[5, 5, 0.05]]).depth, d0)
    with pytest.raises(ProbeMDEError, match="variance head must be one of local, context"):
        settings_from_profile("cpu", variance_head="wide")


def test_init_from_starts_every_model_from_a_trained_one_at_another_resolution(data, tmp_path):
    """--init-from: the 128x128 profiles fine-tune the 64x64 members; here a 32x32 run starts a 16x16 one. With a
    zero learning rate the kept weights are exactly the source's (a head the source lacks stays fresh)."""
    source = tmp_path / "source"
    train(data, source, tiny_settings(epochs=1), log=_quiet)
    small = make_dataset(tmp_path / "data16", res=16)
    fine = tmp_path / "fine"
    train(small, fine, tiny_settings(epochs=1, resolution=(16, 16), lr=0.0, heteroscedastic=True,
                                     init_from=str(source)), log=_quiet)
    for name in ("member_0", "member_1", "rgb_only"):
        before, after = _weights(source, name), _weights(fine, name)
        head = {"log_variance_hidden.weight", "log_variance_hidden.bias", "log_variance.weight", "log_variance.bias"}
        assert set(after) - set(before) == (head if name != "rgb_only" else set())
        for k, v in before.items():
            torch.testing.assert_close(after[k], v, rtol=0, atol=0)
    assert json.loads((fine / "ensemble.json").read_text())["init_from"] == str(source)
    with pytest.raises(ProbeMDEError, match="--init-from: .* is not the profile's network"):
        train(small, tmp_path / "wide", tiny_settings(epochs=1, resolution=(16, 16), widths=[4, 8, 16],
                                                      init_from=str(source)), log=_quiet)
    assert "standard_si" in PROFILES
    assert settings_from_profile("standard_si").resolution == (128, 128)


def test_the_standard_profile_has_four_stages_at_128_and_resolutions_must_fit_them():
    s = settings_from_profile("standard")
    assert s.resolution == (128, 128) and s.widths == [16, 32, 64, 128]
    assert s.heteroscedastic and s.variance_head == "context" and s.calibrate
    with pytest.raises(ProbeMDEError, match="multiple of 16 .4 poolings"):
        settings_from_profile("standard", resolution=(120, 120))
    with pytest.raises(ProbeMDEError, match="model widths must be 3 or 4"):
        settings_from_profile("cpu", widths=[8, 16])


def test_paper_profile_and_cpu_si_keep_the_scale_invariant_ensemble():
    for name in ("paper", "cpu_si"):
        s = settings_from_profile(name)
        assert not s.heteroscedastic and not s.calibrate and s.members == 3
    cpu = settings_from_profile("cpu")
    assert cpu.heteroscedastic and cpu.calibrate
    assert settings_from_profile("cpu_si").resolution == cpu.resolution


def test_touch_noise_corrupts_the_touched_depths_as_the_model_says_and_bad_configs_are_refused(data, tmp_path,
                                                                                                monkeypatch):
    from probemde_core.training import SparseBank, _to_split, load_training_data
    from probemde_core.training.profile import load_touch_noise
    from probemde_core.model.sparse import depth_encoding
    tr, _, _ = load_training_data(data, tiny_settings())
    model = {"bias_m": 0.0003, "std_m": 0.0005, "slip_probability": 0.0, "slip_std_m": 0.0}
    enc = depth_encoding("linear")
    clean = _to_split(tr, SparseBank(tr.depth, 10, 1, DENSITY, 5), enc)
    noisy = _to_split(tr, SparseBank(tr.depth, 10, 1, DENSITY, 5, touch_noise=model), enc)
    ids = np.arange(len(clean.bank))
    _, s0, g0 = clean.batch(ids, torch.device("cpu"))
    _, s1, g1 = noisy.batch(ids, torch.device("cpu"))
    torch.testing.assert_close(g1, g0, equal_nan=True)                   # the ground truth stays exact
    touched = s0 > -1
    assert torch.equal(touched, s1 > -1) and int(touched.sum()) > 200
    err = ((s1 - s0)[touched] * float(enc["scale_m"])).double().numpy()      # linear S = depth / scale_m
    assert abs(err.mean() - 0.0003) < 0.0001 and abs(err.std() - 0.0005) < 0.0001
    cfg = tmp_path / "config"
    (cfg / "profiles").mkdir(parents=True)
    monkeypatch.setenv("PROBEMDE_CONFIG_DIR", str(cfg))
    from probemde_core.config import config_dir
    config_dir.cache_clear()
    try:
        (cfg / "noise.yaml").write_text("bias_m: 0.0\nstd_m: -1\nslip_probability: 0\nslip_std_m: 0\n")
        with pytest.raises(ProbeMDEError, match="spreads must be >= 0"):
            load_touch_noise("noise.yaml")
        (cfg / "noise.yaml").write_text("bias_m: 0.0\nstd_m: 0.001\n")
        with pytest.raises(ProbeMDEError, match="must hold exactly"):
            load_touch_noise("noise.yaml")
    finally:
        config_dir.cache_clear()
    assert load_touch_noise(None) == {}
