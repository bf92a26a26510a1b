"""`probemde train` from the command line: a missing dataset, an unknown model or a bad option is one line, not a
traceback.

Training itself (no CLI) is tested in tests/core/test_training.py."""
import pytest

from probemde_nodes.cli import main


def test_cli_train_reports_a_missing_dataset_in_one_line(tmp_path, capsys):
    assert main(["train", "--data", str(tmp_path / "none"), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("probemde train: error:") and "does not exist" in err and "Traceback" not in err


def test_cli_train_names_an_unknown_model_before_loading_data(tmp_path, capsys):
    args = ["train", "--data", str(tmp_path / "none"), "--out", str(tmp_path / "o"), "--members", "2"]
    assert main(args + ["--models", "member_1,member_2"]) == 2
    err = capsys.readouterr().err
    assert "member_2 not among this run's models (member_0, member_1, rgb_only)" in err and "Traceback" not in err
    with pytest.raises(SystemExit) as exc:
        main(args + ["--models", " , "])
    assert exc.value.code == 2
    assert "expected model names" in capsys.readouterr().err


def test_cli_train_refuses_a_negative_save_interval(tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["train", "--data", str(tmp_path / "none"), "--out", str(tmp_path / "o"), "--save-every", "-5"])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "--save-every" in err and "Traceback" not in err


@pytest.mark.parametrize("flag", ["--reach-touches", "--dense-clusters"])
def test_cli_train_refuses_a_share_of_touch_sets_outside_0_to_1(tmp_path, capsys, flag):
    with pytest.raises(SystemExit) as exc:
        main(["train", "--data", str(tmp_path / "none"), "--out", str(tmp_path / "o"), flag, "1.5"])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert flag in err and "from 0 to 1" in err and "Traceback" not in err

