"""`probemde train` from the command line: a missing dataset is one line, not a traceback.

Training itself (no CLI) is tested in tests/core/test_training.py."""
from probemde_nodes.cli import main


def test_cli_train_reports_a_missing_dataset_in_one_line(tmp_path, capsys):
    assert main(["train", "--data", str(tmp_path / "none"), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("probemde train: error:") and "does not exist" in err and "Traceback" not in err
