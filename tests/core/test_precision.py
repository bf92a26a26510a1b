"""Precision: 'auto' runs bf16 only where the hardware does it natively (elsewhere it is many times slower).

The hardware answer is checked against the CPU's own flags (/proc/cpuinfo), not against the probe the code asks;
the resolution rules are checked with the probe forced each way, against literal expectations."""
import platform
import warnings
from pathlib import Path

import numpy as np
import pytest
import torch

from probemde_core.model.ensemble import Ensemble
from probemde_core.errors import ProbeMDEError
from probemde_core.precision import native_bf16, resolve_precision

from helpers import tiny_ensemble


def cpu_flags() -> set[str] | None:
    """The x86 CPU's feature flags from /proc/cpuinfo; None off Linux x86-64 or where it cannot be read."""
    if platform.system() != "Linux" or platform.machine().lower() not in ("x86_64", "amd64"):
        return None
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return None
    for line in text.splitlines():
        if line.startswith("flags"):
            return set(line.split(":", 1)[1].split())
    return None


def bf16_expected_from_flags(flags: set[str]) -> bool | None:
    """True with bf16 instructions (AVX512-BF16, AMX-BF16); False on a CPU with neither AVX-512 nor AVX-NE-CONVERT
    (oneDNN's reference path, the measured slow case); None in between (AVX-512 without bf16 instructions)."""
    if flags & {"avx512_bf16", "amx_bf16"}:
        return True
    if not flags & {"avx512f", "avx_ne_convert"}:
        return False
    return None


@pytest.fixture
def bf16_probe(monkeypatch):
    """Force the CPU's bf16 answer: ``bf16_probe(True)`` / ``bf16_probe(False)``."""
    def force(native: bool):
        monkeypatch.setattr(torch.ops.mkldnn, "_is_mkldnn_bf16_supported", lambda: native)
    return force


def test_the_flag_oracle_reads_known_cpus():
    sapphire_rapids = {"avx2", "avx512f", "avx512bw", "avx512_bf16", "amx_bf16", "amx_tile"}
    zen4 = {"avx2", "avx512f", "avx512bw", "avx512vl", "avx512_bf16"}
    zen3 = {"avx", "avx2", "fma", "sse4_2"}
    skylake_x = {"avx2", "avx512f", "avx512bw", "avx512vl", "avx512dq"}
    assert [bf16_expected_from_flags(f) for f in (sapphire_rapids, zen4, zen3, skylake_x)] == [True, True, False, None]


def test_the_hardware_answer_agrees_with_the_cpu_flags():
    flags = cpu_flags()
    if flags is None:
        pytest.skip("no /proc/cpuinfo flags (not Linux x86-64): nothing independent to check the probe against")
    expected = bf16_expected_from_flags(flags)
    if expected is None:
        pytest.skip("AVX-512 without bf16 instructions: oneDNN emulates bf16 here; no flag says which way it goes")
    have = sorted(flags & {"avx512_bf16", "amx_bf16", "avx512f", "avx_ne_convert"})
    assert native_bf16("cpu") is expected, f"cpu flags {have}"
    assert resolve_precision("auto") == ("bf16" if expected else "fp32"), f"cpu flags {have}"
    assert resolve_precision(None) == ("bf16" if expected else "fp32")


def test_without_cuda_no_cuda_device_is_native():
    if torch.cuda.is_available():
        pytest.skip("a CUDA device is present")
    assert native_bf16("cuda") is False
    assert resolve_precision("auto", "cuda") == "fp32"


@pytest.mark.parametrize("native, requested, expected", [
    (True, "auto", "bf16"), (True, None, "bf16"), (True, "fp32", "fp32"), (True, "bf16", "bf16"),
    (False, "auto", "fp32"), (False, None, "fp32"), (False, "fp32", "fp32"),
])
def test_resolution_with_the_hardware_forced(bf16_probe, native, requested, expected):
    bf16_probe(native)
    assert native_bf16("cpu") is native
    with warnings.catch_warnings():
        warnings.simplefilter("error")                 # none of these warns
        assert resolve_precision(requested) == expected


def test_asking_for_bf16_without_native_support_warns_and_keeps_it(bf16_probe):
    bf16_probe(False)
    with pytest.warns(RuntimeWarning, match="no native bf16"):
        assert resolve_precision("bf16") == "bf16"


@pytest.mark.parametrize("native", [True, False])
@pytest.mark.parametrize("bad", ["fp8", "BF16", "", "float32"])
def test_unknown_precisions_are_refused_whatever_the_hardware(bf16_probe, native, bad):
    bf16_probe(native)
    with pytest.raises(ValueError, match=f"precision must be one of auto, fp32, bf16, portable, got '{bad}'"):
        resolve_precision(bad)


@pytest.fixture(scope="module")
def tiny_weights(tmp_path_factory):
    return tiny_ensemble(tmp_path_factory.mktemp("tiny"), rgb_only=False)


def test_the_ensemble_runs_in_the_resolved_precision(bf16_probe, tiny_weights):
    rgb = np.random.default_rng(0).random((32, 32, 3)).astype(np.float32)
    depth = {}
    for native, expected in ((True, "bf16"), (False, "fp32")):
        bf16_probe(native)
        ens = Ensemble.load(tiny_weights)
        assert ens.precision == expected
        depth[expected] = ens.predict(rgb, np.zeros((0, 3)), gradient=False).depth
    # bf16 autocast really ran: the depths differ from fp32's, by about bf16's 3 significant digits
    assert not np.array_equal(depth["bf16"], depth["fp32"])
    np.testing.assert_allclose(depth["bf16"], depth["fp32"], rtol=0.05)
    bf16_probe(False)
    with pytest.warns(RuntimeWarning, match="no native bf16"):
        assert Ensemble.load(tiny_weights, precision="bf16").precision == "bf16"     # explicit: kept, with a warning


def test_portable_needs_the_kernels_pinned_before_torch_loads():
    """This process loaded torch with its own kernels: 'portable' is refused, naming what to set; and it is a CPU
    precision."""
    if torch.backends.cpu.get_cpu_capability() == "DEFAULT":
        pytest.skip("this process runs ATen's portable kernels already (a CPU without AVX2, or the pins set)")
    with pytest.raises(ProbeMDEError, match="ATEN_CPU_CAPABILITY=default MKL_CBWR=COMPATIBLE"):
        resolve_precision("portable")
    with pytest.raises(ValueError, match="use it with device cpu"):
        resolve_precision("portable", "cuda")
