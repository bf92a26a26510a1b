"""Precision: 'auto' runs bf16 only where the hardware does it natively (elsewhere it is many times slower)."""
import pytest
import torch

from probemde_core.model.ensemble import Ensemble
from probemde_core.precision import native_bf16, resolve_precision

from helpers import tiny_ensemble


def test_auto_follows_the_hardware_and_explicit_values_are_kept():
    assert resolve_precision("auto") == ("bf16" if native_bf16("cpu") else "fp32")
    assert resolve_precision(None) == resolve_precision("auto")
    assert resolve_precision("fp32") == "fp32"
    with pytest.raises(ValueError, match="precision must be one of auto, fp32, bf16"):
        resolve_precision("fp8")


def test_asking_for_bf16_without_native_support_warns():
    if native_bf16("cpu"):
        pytest.skip("this CPU does bf16 natively: nothing to warn about")
    with pytest.warns(RuntimeWarning, match="no native bf16"):
        assert resolve_precision("bf16") == "bf16"


def test_the_ensemble_runs_in_the_resolved_precision(tmp_path):
    ens = Ensemble.load(tiny_ensemble(tmp_path / "tiny", rgb_only=False))
    assert ens.precision == ("bf16" if torch.ops.mkldnn._is_mkldnn_bf16_supported() else "fp32")
