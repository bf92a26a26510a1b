"""`probemde benchmark --precision portable` (issue 42 item 4): fp32 with the CPU kernels pinned gives the same rows
to the last bit whatever kernels MKL and oneDNN could pick and however many threads run, and a run records the
pins, not the CPU's bf16, as its numerics."""
import json
import os
import subprocess
import sys

from probemde_core.precision import PORTABLE_ENV

PROBEMDE = [sys.executable, "-m", "probemde_nodes.cli"]
ARGS = ["benchmark", "--weights", "cpu", "--seeds", "200000:200001", "--strategies", "probemde,spaced_random",
        "--iterations", "2", "--per-iteration", "3"]


def _rows(tmp_path, name: str, precision: str, **env_extra: str) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in PORTABLE_ENV}      # the CLI pins them itself
    env.update(env_extra)
    out = tmp_path / f"{name}.json"
    done = subprocess.run([*PROBEMDE, *ARGS, "--precision", precision, "--json", str(out)], env=env,
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    doc = json.loads(out.read_text())
    return {"precision": doc["config"]["precision"],
            "rows": {s: per["metrics"] for s, per in doc["per_scene"].items()}}


def test_portable_rows_are_the_same_whatever_kernels_and_threads(tmp_path):
    pinned = _rows(tmp_path, "pinned", "portable")
    capped = _rows(tmp_path, "capped", "portable", MKL_ENABLE_INSTRUCTIONS="AVX2", ONEDNN_MAX_CPU_ISA="AVX2",
                   OMP_NUM_THREADS="1")
    assert pinned["precision"] == capped["precision"] == "portable"
    assert pinned["rows"] == capped["rows"]
    fp32 = _rows(tmp_path, "fp32", "fp32")            # other kernels: the same maths, other last bits
    assert fp32["rows"] != pinned["rows"]
    assert fp32["rows"].keys() == pinned["rows"].keys()


def test_a_run_records_the_pins_as_its_numerics():
    code = ("import json, sys; from probemde_nodes.cli import pin_kernels_if_asked; "
            "pin_kernels_if_asked(['--precision', 'portable']); "
            "from probemde_core.evaluation.provenance import numerics; "
            "print(json.dumps([numerics('cpu', 'portable'), numerics('cpu', 'fp32')]))")
    env = {k: v for k, v in os.environ.items() if k not in PORTABLE_ENV}
    done = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    portable, fp32 = json.loads(done.stdout)
    assert portable["cpu_capability"] == "DEFAULT" and portable["pinned"] == PORTABLE_ENV
    assert "bf16_native" not in portable and "bf16_native" in fp32
