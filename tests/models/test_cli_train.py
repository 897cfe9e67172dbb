"""annfw train: errors map to exit 2; a small identifier run writes its outputs."""

from pathlib import Path

import numpy as np

from annfw.cli import main
from annfw.models import datasets as ds
from tests.models.synth import pid_loop


def test_missing_data_dir_is_input_error(tmp_path, capsys):
    rc = main(["train", "identifier", "--data", str(tmp_path / "nothing"), "--out-dir", str(tmp_path),
               "--quiet"])
    assert rc == 2
    assert "eps_train.csv" in capsys.readouterr().err


def test_bad_user_csv_names_file_and_line(tmp_path, capsys):
    recs = ds.generate(pid_loop)
    ds.write_all(recs, tmp_path)
    bad = tmp_path / "eps_sine.csv"
    lines = bad.read_text().splitlines()
    lines[10] = "0.3,not-a-number,1.0"
    bad.write_text("\n".join(lines) + "\n")
    rc = main(["train", "identifier", "--data", str(tmp_path), "--out-dir", str(tmp_path), "--quiet"])
    err = capsys.readouterr().err
    assert rc == 2 and "eps_sine.csv" in err and "line 11" in err and "r_deg" in err


def test_identifier_best_only_on_user_data(tmp_path, capsys):
    recs = ds.generate(pid_loop)
    ds.write_all(recs, tmp_path / "data")
    out = tmp_path / "id.json"
    rc = main(["train", "identifier", "--data", str(tmp_path / "data"), "--out-dir", str(tmp_path),
               "--no-grid", "--starts", "1", "--model", str(out), "--quiet"])
    assert rc == 0
    from annfw.models.training.model_io import load_narx

    m = load_narx(out)
    assert m.metadata["fits_pct"]["sine"]["free_run"] > 80.0
    assert (tmp_path / "identifier_summary.json").exists()
    assert "TFE free run" in capsys.readouterr().out
