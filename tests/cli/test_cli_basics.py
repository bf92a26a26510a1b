"""The probemde CLI as a user meets it: help, scene rendering, generation, and one-line errors."""
import io
import json
import os
import subprocess
import sys

import numpy as np
import pytest

from helpers import assert_figure

PROBEMDE = [sys.executable, "-m", "probemde_nodes.cli"]


def run(*args, **kw):
    env = {**os.environ, "PROBEMDE_NO_PROGRESS": "1", "OMP_NUM_THREADS": "1"}
    return subprocess.run([*PROBEMDE, *args], capture_output=True, text=True, env=env, timeout=300, **kw)


def assert_one_line_error(result, *needles):
    """Non-zero exit, no traceback, and exactly one 'error:' line that names the problem."""
    assert result.returncode != 0
    assert "Traceback" not in result.stderr, result.stderr
    errors = [ln for ln in result.stderr.splitlines() if "error:" in ln]
    assert len(errors) == 1, result.stderr
    for n in needles:
        assert n in errors[0], result.stderr


def test_help_lists_the_subcommands():
    r = run("--help")
    assert r.returncode == 0
    for name in ("scene", "generate", "import"):
        assert name in r.stdout


def test_scene_writes_rgb_depth_and_preview(tmp_path):
    r = run("scene", "--seed", "200001", "--count", "2", "--resolution", "48x40", "--out", str(tmp_path),
            "--json", str(tmp_path / "r.json"))
    assert r.returncode == 0, r.stderr
    d = tmp_path / "200001_0"
    depth = np.load(d / "depth.npy")
    assert depth.shape == (40, 48) and depth.dtype == np.float32
    for name in ("depth_mm.png", "scene.json"):
        assert (d / name).stat().st_size > 0
    for name in ("rgb.png", "depth_color.png"):               # the scene's own pixels, drawn edge to edge
        assert_figure(d / name, (48, 40), min_ink=0.5, min_colour=0.3, size_tolerance=0.0)
    # two scenes: RGB above depth, every one of the four images drawn
    assert_figure(tmp_path / "preview.png", (580, 540), (2, 2), min_ink=0.4, min_colour=0.2)
    report = json.loads((tmp_path / "r.json").read_text())
    assert [s["seed"] for s in report["scenes"]] == [200001, 200002]
    # the written scene.json renders the same image again
    r2 = run("scene", "--from-json", str(d / "scene.json"), "--resolution", "48x40", "--out", str(tmp_path / "again"))
    assert r2.returncode == 0, r2.stderr
    assert np.array_equal(np.load(tmp_path / "again" / "200001_0" / "depth.npy"), depth, equal_nan=True)


def test_generate_cli_then_resume_is_quick(tmp_path):
    args = ("generate", "--out", str(tmp_path / "d"), "--scenes", "3", "--views", "1", "--resolution", "16")
    r = run(*args)
    assert r.returncode == 0, r.stderr
    assert "1 train, 1 val, 1 test" in r.stdout
    assert run(*args).returncode == 0


@pytest.mark.parametrize("args, needle", [
    (("frobnicate",), "invalid choice"),
    (("generate", "--out", "x", "--scenes", "-3"), "positive integer"),
    (("scene", "--out", "x", "--resolution", "0x5"), "resolution"),
    (("scene", "--out", "x", "--bogus"), "unrecognized arguments"),
    # ranges checked before any work (issue 13): these once gave tracebacks, partial datasets or minutes of work
    (("scene", "--out", "x", "--fov", "180"), "field of view between 1 and 179"),
    (("generate", "--out", "x", "--scenes", "3", "--fov", "nan"), "field of view"),
    (("scene", "--out", "x", "--seed", str(2**70)), "a seed from 0 to 2147483647"),
    (("scene", "--out", "x", "--resolution", "100000"), "larger than 4096"),
    (("session", "--min-gain", "inf"), "non-negative number"),
    (("session", "--foxglove", "99999"), "port 99999 is not in 1-65535"),
    (("session", "--foxglove", "web"), "'web' is not a port number"),
    (("session", "--camera-size", "64"), "'64' is not WIDTHxHEIGHT"),
    (("session", "--camera-size", "4x4"), "outside 8x8 .. 4096x4096"),
    (("session", "--output-resolution", "full"), "output_resolution 'full' is not one of 'model', 'camera'"),
    # before any node starts: the camera's default size is read from the ensemble
    (("session", "--weights", "/nonexistent/ensemble"), "ensemble directory '/nonexistent/ensemble' does not exist"),
    (("replay", "bag", "--clock", "-1"), "--clock"),
    (("import", "--rgb", "r", "--depth", "d", "--out", "x", "--intrinsics", "nan,1,2,3"), "finite with fx, fy > 0"),
    # beyond int64 or 32-bit seeds, NaN (issue 36): once int64 overflow tracebacks
    (("scene", "--out", "x", "--view", "99999999999999999999"), "a view index from 0 to 2147483647"),
    (("probe", "--seed", "99999999999999999999", "--pixels", "1,1"), "a seed from 0 to 2147483647"),
    (("train", "data", "out", "--seed", "-1"), "a seed from 0 to 2147483647"),
    (("generate", "--out", "x", "--scenes", str(2**63)), "a positive integer up to 2147483647"),
    (("replay", "bag", "--rate", "nan"), "positive number"),
])
def test_bad_arguments_are_one_line_errors(args, needle):
    assert_one_line_error(run(*args), needle)


def test_unwritable_output(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    assert_one_line_error(run("scene", "--out", str(blocker / "sub"), "--resolution", "8"), "cannot create")
    assert_one_line_error(run("generate", "--out", str(blocker), "--scenes", "1", "--resolution", "8"),
                          "not a directory")


def test_corrupt_scene_json(tmp_path):
    bad = tmp_path / "scene.json"
    bad.write_text('{"version": 1, "radius_mm": 8}')
    assert_one_line_error(run("scene", "--from-json", str(bad), "--out", str(tmp_path / "o")), "lacks")
    bad.write_text("{oops")
    assert_one_line_error(run("scene", "--from-json", str(bad), "--out", str(tmp_path / "o")), "not valid JSON")
    # a seed beyond int64 (once an overflow traceback in the renderer) and a NaN camera translation (issue 36)
    scene = run("scene", "--seed", "200001", "--resolution", "8", "--out", str(tmp_path / "good"))
    assert scene.returncode == 0, scene.stderr
    good = json.loads((tmp_path / "good" / "200001_0" / "scene.json").read_text())
    bad.write_text(json.dumps({**good, "seed": 10**30}))
    assert_one_line_error(run("scene", "--from-json", str(bad), "--out", str(tmp_path / "o")),
                          "scene field 'seed' = 1000000000000000000000000000000 is not an integer from 0")
    good["camera_pose"][1][3] = float("nan")
    bad.write_text(json.dumps(good))
    assert_one_line_error(run("scene", "--from-json", str(bad), "--out", str(tmp_path / "o")),
                          "camera_pose must be a 4x4 rigid transform of finite numbers")


def test_import_refuses_implausible_depth_and_warns_of_negative_depth(tmp_path):
    import cv2

    rgb, depth = tmp_path / "rgb", tmp_path / "depth"
    rgb.mkdir()
    depth.mkdir()
    for i in range(2):
        cv2.imwrite(str(rgb / f"f{i}.png"), np.full((8, 10, 3), 100, np.uint8))
        np.save(depth / f"f{i}.npy", np.full((8, 10), 0.05, np.float32))
    np.save(depth / "f1.npy", np.full((8, 10), 1e30, np.float32))        # issue 36: once imported silently
    args = ("import", "--rgb", str(rgb), "--depth", str(depth), "--fov", "80")
    assert_one_line_error(run(*args, "--out", str(tmp_path / "a")),
                          "f1.npy' reaches 1e+30 m, beyond the plausible 10 m")
    half_negative = np.full((8, 10), 0.05, np.float32)
    half_negative[:4] = -0.05
    np.save(depth / "f1.npy", half_negative)
    r = run(*args, "--out", str(tmp_path / "b"))
    assert r.returncode == 0, r.stderr
    assert [ln for ln in r.stderr.splitlines() if ln.startswith("warning:")] == [
        "warning: 1 of 2 depth maps hold negative depths, stored as NaN (invalid): check the depth's sign convention"]


class _Stream(io.StringIO):
    def __init__(self, tty: bool) -> None:
        super().__init__()
        self.tty = tty

    def isatty(self) -> bool:
        return self.tty


@pytest.mark.parametrize("tty", [False, True])
def test_progress_bars_draw_only_on_a_terminal(monkeypatch, tty):
    """`probemde replay 2> file` (or any command piped) gets no bar redraws; a terminal still gets its bar."""
    from probemde_nodes.cli.common import progress

    monkeypatch.delenv("PROBEMDE_NO_PROGRESS", raising=False)
    stream = _Stream(tty)
    monkeypatch.setattr(sys, "stderr", stream)
    bar = progress(total=50, desc="replay x1", unit="msg")
    for _ in range(50):
        bar.update(1)
    bar.close()
    assert ("replay x1" in stream.getvalue()) == tty, stream.getvalue()
