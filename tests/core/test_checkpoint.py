"""Checkpoints: safetensors + JSON config, and clear errors for anything wrong."""
import json
import pickle
import re
import resource

import pytest
import torch

from probemde_core.model.checkpoint import (load_checkpoint, read_checkpoint_config, read_ensemble_index,
                                      save_checkpoint, write_ensemble_index)
from probemde_core.errors import CheckpointError
from probemde_core.model.sparse import DEPTH_ENCODING
from probemde_core.model.unet import DepthUNet

CFG = {"profile": "cpu", "resolution": [16, 16], "depth_encoding": DEPTH_ENCODING, "seed": 3,
       "data_manifest_hash": "abc123", "val_loss": 0.1, "epoch": 2}


@pytest.fixture
def saved(tmp_path):
    torch.manual_seed(0)
    m = DepthUNet((4, 8, 8), init_log_depth=-3.0)
    save_checkpoint(tmp_path / "member_0", m, CFG)
    return tmp_path / "member_0", m


def test_round_trip_restores_weights_and_config(saved):
    stem, m = saved
    loaded, cfg = load_checkpoint(stem)
    for k, v in m.state_dict().items():
        torch.testing.assert_close(loaded.state_dict()[k], v, rtol=0, atol=0)
    assert cfg["architecture"] == m.architecture() and cfg["seed"] == 3
    assert cfg["depth_encoding"] == DEPTH_ENCODING and cfg["data_manifest_hash"] == "abc123"
    # stem, .json and .safetensors all name the same checkpoint
    load_checkpoint(stem.with_suffix(".json"))
    load_checkpoint(stem.with_suffix(".safetensors"))
    assert not loaded.training


def test_missing_files_are_named(saved, tmp_path):
    with pytest.raises(CheckpointError, match="nothere.json.*does not exist"):
        load_checkpoint(tmp_path / "nothere")
    stem, _ = saved
    stem.with_suffix(".safetensors").unlink()
    with pytest.raises(CheckpointError, match="member_0.safetensors.*does not exist"):
        load_checkpoint(stem)


def test_corrupt_or_swapped_weights_are_caught(saved):
    stem, _ = saved
    w = stem.with_suffix(".safetensors")
    data = bytearray(w.read_bytes())
    data[-5] ^= 0xFF
    w.write_bytes(bytes(data))
    with pytest.raises(CheckpointError, match="SHA-256"):
        load_checkpoint(stem)


def test_non_finite_weights_are_refused_at_load(tmp_path):
    m = DepthUNet((4, 8, 8))
    with torch.no_grad():
        m.enc2.weight[0, 0, 0, 0] = float("nan")          # a diverged run (issue 13: the session waited 600 s)
    save_checkpoint(tmp_path / "member_0", m, CFG)
    with pytest.raises(CheckpointError, match="non-finite values \\(tensor 'enc2.weight'\\)"):
        load_checkpoint(tmp_path / "member_0")


def test_truncated_weights_with_matching_hash_report_corrupt_file(saved):
    stem, _ = saved
    w = stem.with_suffix(".safetensors")
    w.write_bytes(w.read_bytes()[:100])
    _rehash(stem)
    with pytest.raises(CheckpointError, match="corrupt or not safetensors"):
        load_checkpoint(stem)


def test_a_pickle_is_never_unpickled(saved, tmp_path):
    stem, m = saved
    w = stem.with_suffix(".safetensors")
    marker = tmp_path / "pwned"
    w.write_bytes(pickle.dumps(_Evil(str(marker))))
    _rehash(stem)
    with pytest.raises(CheckpointError):
        load_checkpoint(stem)
    assert not marker.exists()


def test_wrong_architecture_or_expectation_mismatch(saved):
    stem, _ = saved
    cfg = json.loads(stem.with_suffix(".json").read_text())
    cfg["architecture"]["widths"] = [8, 8, 8]
    stem.with_suffix(".json").write_text(json.dumps(cfg))
    with pytest.raises(CheckpointError, match="does not fit"):
        load_checkpoint(stem)
    cfg["architecture"]["widths"] = [4, 8, 8]
    stem.with_suffix(".json").write_text(json.dumps(cfg))
    with pytest.raises(CheckpointError, match="resolution"):
        load_checkpoint(stem, expect={"resolution": (32, 32)})
    load_checkpoint(stem, expect={"resolution": (16, 16)})  # tuples and lists compare alike


@pytest.mark.parametrize("text, msg", [("{not json", "not valid JSON"),
                                       ('{"format": "other"}', "not a ProbeMDE checkpoint"),
                                       ('{"format": "probemde-checkpoint", "version": 99}', "version 99"),
                                       ('{"format": "probemde-checkpoint", "version": 1}', "lacks")])
def test_bad_config_files(saved, text, msg):
    stem, _ = saved
    stem.with_suffix(".json").write_text(text)
    with pytest.raises(CheckpointError, match=msg):
        read_checkpoint_config(stem)


@pytest.mark.parametrize("mutate, msg", [
    # wrong types, missing keys, wrong sizes, huge sizes (issue 36: KeyError, TypeError and a 36 GB allocation)
    (lambda c: c["architecture"].update(sparse_channels=10**6), "'sparse_channels' = 1000000 is not an integer"),
    (lambda c: c["architecture"].update(sparse_channels="4"), "'sparse_channels' = '4' is not an integer"),
    (lambda c: c["architecture"].update(widths="abc"), "'widths' must be a list of 3 or 4"),
    (lambda c: c["architecture"].update(widths=[4, 8, 10**5]), "'widths' entry = 100000"),
    (lambda c: c["architecture"].update(log_variance_head="yes"), "'log_variance_head' must be true or false"),
    (lambda c: c.update(architecture=[1]), "architecture must be a JSON object"),
    (lambda c: c.update(resolution="16x16"), "'resolution' must be [width, height]"),
    (lambda c: c.update(resolution=[16, -16]), "'resolution' side = -16"),
    (lambda c: c.update(depth_encoding={}), "'depth_encoding' must name sparse"),
    (lambda c: c["depth_encoding"].update(scale_m=float("nan")), "'depth_encoding' scale_m = nan"),
    (lambda c: c.update(weights_sha256=5), "'weights_sha256' must be a string"),
])
def test_config_values_are_checked_naming_the_key(saved, mutate, msg):
    stem, _ = saved
    cfg = json.loads(stem.with_suffix(".json").read_text())
    mutate(cfg)
    stem.with_suffix(".json").write_text(json.dumps(cfg))
    with pytest.raises(CheckpointError, match=re.escape(msg)):
        load_checkpoint(stem)


def test_an_architecture_the_weights_do_not_fit_is_refused_before_the_network_is_built(saved):
    """Sizes within the limits but not those of the weights: found on the meta device, so the (here ~1 GB)
    network the config names is never allocated."""
    stem, _ = saved
    cfg = json.loads(stem.with_suffix(".json").read_text())
    cfg["architecture"].update(widths=[2048, 2048, 2048], sparse_channels=1024)
    stem.with_suffix(".json").write_text(json.dumps(cfg))
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    with pytest.raises(CheckpointError, match=r"tensor 'dec1.bias' is \(4,\) in the weights, \(2048,\) in the arch"):
        load_checkpoint(stem)
    assert resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before < 300_000      # kB


def test_ensemble_index_round_trip_and_errors(tmp_path):
    with pytest.raises(CheckpointError, match="does not exist"):
        read_ensemble_index(tmp_path / "none")
    with pytest.raises(CheckpointError, match="not a ProbeMDE ensemble"):
        read_ensemble_index(tmp_path)
    write_ensemble_index(tmp_path, ["member_0"], "rgb_only", {"profile": "cpu"})
    assert read_ensemble_index(tmp_path)["members"] == ["member_0"]
    write_ensemble_index(tmp_path, [], None, {})
    with pytest.raises(CheckpointError, match="no members"):
        read_ensemble_index(tmp_path)
    write_ensemble_index(tmp_path, ["../other/member_0"], None, {})
    with pytest.raises(CheckpointError, match="names a model '../other/member_0'"):
        read_ensemble_index(tmp_path)


class _Evil:
    def __init__(self, path):
        self.path = path

    def __reduce__(self):
        return (open, (self.path, "w"))


def _rehash(stem):
    from probemde_core.model.checkpoint import file_sha256
    cfg = json.loads(stem.with_suffix(".json").read_text())
    cfg["weights_sha256"] = file_sha256(stem.with_suffix(".safetensors"))
    stem.with_suffix(".json").write_text(json.dumps(cfg))
