"""Checkpoints: safetensors + JSON config, and clear errors for anything wrong."""
import json
import pickle

import pytest
import torch

from probemde_core.checkpoint import (load_checkpoint, read_checkpoint_config, read_ensemble_index,
                                      save_checkpoint, write_ensemble_index)
from probemde_core.errors import CheckpointError
from probemde_core.sparse import DEPTH_ENCODING
from probemde_core.unet import DepthUNet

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


class _Evil:
    def __init__(self, path):
        self.path = path

    def __reduce__(self):
        return (open, (self.path, "w"))


def _rehash(stem):
    from probemde_core.checkpoint import file_sha256
    cfg = json.loads(stem.with_suffix(".json").read_text())
    cfg["weights_sha256"] = file_sha256(stem.with_suffix(".safetensors"))
    stem.with_suffix(".json").write_text(json.dumps(cfg))
