"""`probemde session --camera-info`: a calibration file that cannot be used stops the session before anything starts,
with one line and exit code 2 (every check of the file: tests/core/test_camera_calibration.py)."""
import os
import subprocess
import sys

import pytest

PROBEMDE = [sys.executable, "-m", "probemde_nodes.cli"]
GOOD_K = "[40, 0, 31.5, 0, 40, 31.5, 0, 0, 1]"


@pytest.mark.parametrize("content, needle", [
    (f"image_width: 64\nimage_height: 64\ncamera_matrix: {{rows: 3, cols: 3, data: {GOOD_K}}}\n"
     "distortion_model: plumb_bob\ndistortion_coefficients: {rows: 1, cols: 5, data: [0.1, .nan, 0, 0, 0]}\n",
     "distortion_coefficients"),
    (None, "cannot read camera info file"),
])
def test_session_refuses_a_bad_camera_info_file_in_one_line(tmp_path, content, needle):
    path = tmp_path / "BAD.yaml"
    if content is not None:
        path.write_text(content)
    env = {**os.environ, "PROBEMDE_NO_PROGRESS": "1"}
    r = subprocess.run([*PROBEMDE, "session", "--camera-info", str(path), "--out", str(tmp_path / "s")],
                       capture_output=True, text=True, env=env, timeout=120)
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "BAD.yaml" in lines[0] and needle in lines[0], r.stderr
    assert not (tmp_path / "s").exists(), "nothing started"
