"""The tools that make a shipped artefact or run a pre-registered block, as `probemde` commands: each answers
--help with the options its docstring lists; `compare` pairs runs at equal simulated time; `run report`
reproduces the committed pre-registered block from its rows (the run directory itself: test_cli_run.py);
`calibrate` writes a touch-noise config the trainer reads."""
import json
import re
from pathlib import Path

import numpy as np
import pytest

from helpers import run_doc
from probemde_core.errors import ProbeMDEError
from probemde_core.evaluation import paired_runs
from probemde_nodes.cli import main

ROOT = Path(__file__).resolve().parents[2]
RUNS = ROOT / "runs"
CLI = ROOT / "src" / "probemde_nodes" / "probemde_nodes" / "cli"
#: the commands, and their actions
COMMANDS = {"calibrate": [], "run": ["plan", "go", "status", "report"], "compare": []}
#: An option in a docstring's usage line, not a word with a dash in it.
OPTION = re.compile(r"(?<![\w-])--[a-z][a-z0-9-]*")


def probemde(args: list[str], capsys) -> tuple[int, str, str]:
    """(exit status, stdout, stderr) of `probemde ARGS`, run in this process."""
    try:
        code = main([str(a) for a in args])
    except SystemExit as stop:                  # --help and argument errors
        code = 0 if stop.code is None else stop.code
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def documented_options(name: str) -> set[str]:
    """The options in the usage lines of a command's module docstring (`probemde <name> ...` and the lines that go
    on with it), up to a `--` after which the arguments belong to another command."""
    doc = (CLI / f"{name}.py").read_text().split('"""')[1]
    options, going_on, passed_on = set(), False, False
    for line in doc.splitlines():
        starts = line.strip().startswith(f"probemde {name}")
        going_on = starts or (going_on and line.startswith(" " * 8))
        passed_on = going_on and not starts and passed_on
        if going_on and not passed_on:
            options |= set(OPTION.findall(line.split(" -- ")[0]))
            passed_on = " -- " in line
    return options


def argument_lists(help_text: str) -> str:
    """An argparse help's usage and argument lists, without its description and examples."""
    usage, _, rest = help_text.partition("\n\n")
    lists = re.search(r"^(positional arguments|options|optional arguments):", rest, re.M)
    return usage + "\n" + (rest[lists.start():].split("\nexamples:")[0] if lists else "")


@pytest.mark.parametrize("name", sorted(COMMANDS))
def test_a_command_answers_help_with_the_options_its_docstring_lists(name, capsys):
    code, out, _ = probemde([name, "--help"], capsys)
    assert code == 0 and out.startswith("usage: probemde"), out[:300]
    listed = argument_lists(out)
    for action in COMMANDS[name]:
        code, sub, _ = probemde([name, action, "--help"], capsys)
        assert code == 0 and sub.startswith("usage:"), sub[:300]
        listed += argument_lists(sub)
    documented = documented_options(name)
    assert documented, f"cli/{name}.py's docstring has no usage line"
    missing = sorted(o for o in documented if not re.search(rf"{o}(?![\w-])", listed))
    assert not missing, f"cli/{name}.py's docstring lists options its parser does not have: {missing}"


def test_the_general_help_lists_the_tools_after_bag(capsys):
    code, out, _ = probemde(["--help"], capsys)
    assert code == 0
    assert [n for n in ("bag", "calibrate", "run", "compare") if re.search(rf"^    {n} ", out, re.M)] == [
        "bag", "calibrate", "run", "compare"]
    assert out.index("\n    bag ") < out.index("\n    calibrate ") < out.index("\n    run ") < out.index("\n    compare ")


def test_equal_time_reads_the_other_run_where_it_had_probed_as_long(tmp_path, capsys):
    b = run_doc([1, 2], [[0.10, 0.08, 0.06], [0.20, 0.10, 0.05]], [[0.0, 10.0, 30.0], [0.0, 20.0, 40.0]])
    np.testing.assert_allclose(paired_runs.values_at_seconds(b, "random", "abs_rel", np.array([20.0, 50.0])),
                               [0.07, 0.05])                       # between iterations; past its end, its last
    a = run_doc([1, 2], [[0.10, 0.07], [0.20, 0.05]], [[0.0, 20.0], [0.0, 40.0]])
    at = paired_runs.compare_at_equal_time(a, b, ["abs_rel"])["random"]["abs_rel"]
    assert at["a"] == pytest.approx(0.06) and at["b"] == pytest.approx(0.06) and at["diff"] == pytest.approx(0.0)
    ideal = {"config": {}, "per_scene": {"random": {"seeds": [1, 2], "metrics": a["per_scene"]["random"]["metrics"]}}}
    with pytest.raises(ProbeMDEError, match="probing seconds"):
        paired_runs.compare_at_equal_time(a, ideal, ["abs_rel"])
    # the same through the command: A at its end (0.06) against B at A's seconds (0.06)
    for name, doc in (("a", a), ("b", b), ("ideal", ideal)):
        (tmp_path / f"{name}.json").write_text(json.dumps(doc))
    code, out, err = probemde(["compare", tmp_path / "a.json", tmp_path / "b.json", "--label-a", "short",
                               "--label-b", "long", "--metrics", "abs_rel", "--equal-time"], capsys)
    assert code == 0, err
    assert "2 scenes, paired per scene; short = " in out
    assert "| random | abs_rel | 0.06 | 0.055 | -0.005 ± " in out                 # both at their ends
    assert "| short | long at short's seconds | long at short's seconds − short (95 % CI) |" in out
    assert "| random | abs_rel | 0.06 | 0.06 | +0 ± 0 | nan | +0.0 % |" in out     # at equal time
    assert f"reproduce: probemde compare {tmp_path / 'a.json'} {tmp_path / 'b.json'} --label-a short --label-b long " \
           "--metrics abs_rel --equal-time" in out
    code, _, err = probemde(["compare", tmp_path / "a.json", tmp_path / "ideal.json", "--equal-time"], capsys)
    assert code == 2 and err.count("error:") == 1 and "probing seconds" in err and "Traceback" not in err


def test_run_report_reproduces_the_pre_registered_block_from_its_committed_rows(capsys):
    code, out, err = probemde(["run", "report", RUNS / "block470"], capsys)
    assert code == 0, err
    assert "470 of 470 planned scenes of" in out and "(seeds 200880:201350)" in out
    # docs/RESULTS.md, "Do touches help?" and "Does uncertainty choose better touches?"
    assert "| spaced_random | 0.0701 | 0.0683 | -0.0017 ± 0.0012 | 0.00608 | 0.00608 | lookahead beats " \
           "spaced_random |" in out
    assert "| farthest_point | 0.0694 | 0.0683 | -0.0011 ± 0.0011 | 0.0448 | 0.0448 | lookahead beats " \
           "farthest_point |" in out
    assert "| Look-ahead (beyond the paper) | 0.127 ± 0.005 | 0.101 ± 0.004 | 0.084 ± 0.003 | 0.075 ± 0.002 | " \
           "0.071 ± 0.002 | 0.068 ± 0.002 |" in out
    assert "| Spaced Random | 2.925 ± 0.116 | 2.536 ± 0.098 | 2.361 ± 0.089 | 2.257 ± 0.082 | 2.201 ± 0.076 | " \
           "2.176 ± 0.074 |" in out
    assert "| Look-ahead (beyond the paper) | -0.002 ± 0.001 (p 0.006, -2.5 %) | 0.031 ± 0.024 (p 0.011, +1.4 %) |" \
           in out
    assert "| Spaced Random | 35.9 | 23.5 | 261.0 ± 6.0 | 0.127 → 0.070 |" in out


def test_calibrate_writes_a_config_the_trainer_reads(capsys, tmp_path):
    from probemde_core.training.profile import load_touch_noise
    path = tmp_path / "touch_noise.yaml"
    code, out, err = probemde(["calibrate", "--scenes", "1", "--probes", "4", "--resolution", "16",
                               "--write", path], capsys)
    assert code == 0, err
    contacts = int(re.search(r"^(\d+) contacts of 4 probes on 1 training scenes at 16x16$", out, re.M).group(1))
    assert 1 <= contacts <= 4
    model = load_touch_noise(str(path))                  # what `probemde train --touch-noise` loads
    bias_mm = float(re.search(r"after the configured offset: bias ([+-][\d.]+) mm", out).group(1))
    assert model["bias_m"] * 1e3 == pytest.approx(bias_mm, abs=5e-4) and model["std_m"] >= 0
    assert "# Written by: probemde calibrate --scenes 1 --probes 4 --resolution 16" in path.read_text()
    assert "reproduce: probemde calibrate --scenes 1 --probes 4 --resolution 16" in out
