"""The tools that make a shipped artefact or run a pre-registered block, as `probemde` commands: each answers
--help with the options its docstring lists; `compare` pairs runs at equal simulated time; a block refuses another
plan, counts its chunks without reading them, joins only chunks run alike and reproduces the committed block's
report; `calibrate` writes a touch-noise config the trainer reads."""
import json
import re
from pathlib import Path

import numpy as np
import pytest

from helpers import assert_figure, run_doc
from probemde_core.errors import ProbeMDEError
from probemde_core.evaluation import block, paired_runs
from probemde_nodes.cli import main

ROOT = Path(__file__).resolve().parents[2]
RUNS = ROOT / "runs"
CLI = ROOT / "src" / "probemde_nodes" / "probemde_nodes" / "cli"
#: the commands, and their actions
COMMANDS = {"calibrate": [], "block": ["run", "status", "report"], "compare": []}
#: An option in a docstring's usage line, not a word with a dash in it.
OPTION = re.compile(r"(?<![\w-])--[a-z][a-z0-9-]*")
PLAN = {"seeds": [100, 130], "chunk": 10, "benchmark_args": ["--probe", "arm"]}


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
    assert [n for n in ("bag", "calibrate", "block", "compare") if re.search(rf"^    {n} ", out, re.M)] == [
        "bag", "calibrate", "block", "compare"]
    assert out.index("    bag ") < out.index("    calibrate ") < out.index("    block ") < out.index("    compare ")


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


def test_a_block_refuses_another_plan_and_counts_chunks_unread(tmp_path, capsys):
    (tmp_path / "block.json").write_text(json.dumps({**PLAN, "commit": "0123456789"}))
    code, _, err = probemde(["block", "run", "--seeds", "100:130", "--chunk", "10", "--out", tmp_path, "--",
                             "--probe", "arm", "--retries", "2"], capsys)
    assert code == 2 and "holds a block planned as" in err and err.count("error:") == 1
    chunks = block.chunk_paths(tmp_path, 100, 130, 10)
    assert [(a, b) for a, b, _ in chunks] == [(100, 110), (110, 120), (120, 130)]
    chunks[1][2].write_text("not even JSON: status must not read it")
    chunks[2][2].with_suffix(".partial.json").write_text("{}")       # a chunk cut short counts as not done
    code, out, err = probemde(["block", "status", tmp_path], capsys)
    assert code == 0, err
    assert "1 of 3 chunks finished" in out and "; next: 100:110" in out
    code, _, err = probemde(["block", "status", tmp_path / "none"], capsys)
    assert code == 2 and "no block" in err
    code, _, err = probemde(["block", "run", "--seeds", "100:130", "--out", tmp_path, "--", "--seeds", "1:2"], capsys)
    assert code == 2 and "--seeds is the block's to set" in err


def test_a_block_joins_only_chunks_run_alike(tmp_path, capsys):
    for (lo, hi), jobs in (((100, 102), 2), ((102, 104), 1)):      # jobs may differ between chunks
        doc = run_doc(range(lo, hi), [[0.1, 0.05]] * 2, [[0.0, 5.0]] * 2, seeds=[lo, hi], jobs=jobs)
        (tmp_path / f"chunk_{lo}_{hi}.json").write_text(json.dumps(doc))
    config, values = block.joined(tmp_path)
    assert values["random"]["seeds"].tolist() == [100, 101, 102, 103] and config == {"touch": "arm"}
    odd = run_doc([104], [[0.1, 0.05]], [[0.0, 5.0]], seeds=[104, 105], retries=2)
    (tmp_path / "chunk_104_105.json").write_text(json.dumps(odd))
    with pytest.raises(ProbeMDEError, match="not run with the same settings"):
        block.joined(tmp_path)
    code, _, err = probemde(["block", "report", tmp_path, "--planner", "random", "--baselines", ""], capsys)
    assert code == 2 and "not run with the same settings" in err and err.count("error:") == 1


def test_a_block_reports_every_strategy_and_draws_its_figures(tmp_path, capsys):
    for lo, curves in ((100, [[0.10, 0.08, 0.05], [0.20, 0.10, 0.10]]), (102, [[0.10, 0.09, 0.06]] * 2)):
        doc = run_doc(range(lo, lo + 2), curves, [[0.0, 10.0, 30.0]] * 2, seeds=[lo, lo + 2], per_iteration=5)
        doc["per_scene"]["lookahead"] = run_doc(range(lo, lo + 2), [[a, a * 0.9, a * 0.4] for a, *_ in curves],
                                                [[0.0, 12.0, 40.0]] * 2)["per_scene"]["random"]
        (tmp_path / f"chunk_{lo}_{lo + 2}.json").write_text(json.dumps(doc))
    merged = block.merged(tmp_path)
    assert merged["config"]["scenes"] == 4 and merged["config"]["seeds"] == [100, 104]
    assert [e["probes"] for e in merged["results"]["random"]] == [0, 5, 10]
    assert merged["results"]["random"][-1]["mean"]["abs_rel"] == pytest.approx((0.05 + 0.10 + 0.06 + 0.06) / 4)
    assert merged["probing_seconds"]["lookahead"]["mean"] == pytest.approx([0.0, 12.0, 40.0])
    figures = tmp_path / "figures"
    code, out, err = probemde(["block", "report", tmp_path, "--planner", "lookahead", "--baselines", "random",
                               "--figures", figures], capsys)
    assert code == 0, err
    assert "| random | 0.0675 | 0.0500 | -0.0175 ± " in out and "| 0.125 | -25.9 % |" in out   # Wilcoxon: 4 of 4
    # random's AbsRel per scene 0 -> budget: -50 %, -50 %, -40 %, -40 %: mean -45 %; 8 contacts of 10 attempts
    assert "| random | 0.1250 | 0.0675 | -45.0 ± " in out and "| 10.0 | 8.0 | 30.0 |" in out
    assert "| lookahead | 0.1250 | 0.0500 | -60.0 ± 0.0 % |" in out     # the same change on every scene
    assert f"reproduce: probemde block report {tmp_path} --planner lookahead --baselines random --figures {figures}" \
        in out
    assert_figure(figures / "metrics_vs_probes.png", (1352, 520), (1, 2))
    assert_figure(figures / "metrics_vs_seconds.png", (1352, 520), (1, 2))
    code, _, err = probemde(["block", "report", tmp_path, "--planner", "greedy_gradient"], capsys)
    assert code == 2 and "no strategy 'greedy_gradient' in the block (it has random, lookahead)" in err


def test_block_report_reproduces_the_pre_registered_block_from_its_committed_chunks(capsys):
    code, out, err = probemde(["block", "report", RUNS / "block470", "--planner", "lookahead",
                               "--baselines", "spaced_random,farthest_point"], capsys)
    assert code == 0, err
    assert "470 scenes (200880–201349)" in out
    # docs/RESULTS.md, "Do touches help?" and "Does uncertainty choose better touches?"
    assert "| spaced_random | 0.0701 | 0.0683 | -0.0017 ± 0.0012 | 0.00608 | 0.00193 | -2.5 % |" in out
    assert "| farthest_point | 0.0694 | 0.0683 | -0.0011 ± 0.0011 | 0.0448 | 0.367 | -1.6 % |" in out
    assert "| spaced_random | 0.1270 | 0.0701 | -37.4 ± 2.3 % | 2.925 → 2.176 | 35.9 | 23.5 | 261.0 |" in out
    assert "| lookahead | 0.1270 | 0.0683 | -38.5 ± 2.4 % | 2.925 → 2.206 | 37.4 | 22.8 | 267.9 |" in out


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
