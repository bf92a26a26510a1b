"""`probemde probe` from the command line: the documented JSON and one-line errors.

Probing itself (no CLI) is tested in tests/core/test_arm_probe.py."""
import json

import pytest

from probemde_core.arm.probe import SAFETY_STOPS, STATUSES
from probemde_core.config import split_seed_ranges
from probemde_nodes.cli import main

TEST_SEEDS = split_seed_ranges()["test"]


def test_cli_probe_writes_the_documented_json(tmp_path, capsys):
    out = tmp_path / "probes.json"
    rc = main(["probe", "--seed", str(TEST_SEEDS[0]), "--pixels", "20,20", "1,1", "--resolution", "40",
               "--json", str(out)])
    assert rc == 0
    data = json.loads(out.read_text())
    assert list(data) == ["probes"] and len(data["probes"]) == 2
    for p in data["probes"]:
        assert set(p) == {"pixel", "arm", "status", "safety_stop", "depth_m", "gt_depth_m", "error_m", "duration_s",
                          "max_penetration_m", "max_body_penetration_m"}
        assert p["status"] in STATUSES and p["arm"] in ("right", "left")
        assert (p["safety_stop"] in SAFETY_STOPS) == (p["status"] == "safety_stop")
    assert data["probes"][0]["pixel"] == [20.0, 20.0]
    assert "pixel (20, 20)" in capsys.readouterr().out


def test_cli_probe_with_one_arm(tmp_path, capsys):
    out = tmp_path / "probes.json"
    assert main(["probe", "--seed", str(TEST_SEEDS[0]), "--pixels", "14,13", "--resolution", "40", "--arms", "left",
                 "--json", str(out)]) == 0
    (p,) = json.loads(out.read_text())["probes"]
    assert p["arm"] == "left" and p["status"] == "contact"
    assert "left arm" not in capsys.readouterr().out            # one arm: no arm column


def test_cli_probe_errors(tmp_path, capsys):
    rc = main(["probe", "--seed", str(TEST_SEEDS[0]), "--pixels", "5,5", "40,2", "--resolution", "40"])
    assert rc == 2
    err = capsys.readouterr().err
    assert "40,2" in err and "outside the 40x40 image" in err and "Traceback" not in err
    with pytest.raises(SystemExit) as exc:
        main(["probe", "--seed", "1", "--pixels", "5;5"])
    assert exc.value.code == 2
    assert "expected a pixel u,v" in capsys.readouterr().err
