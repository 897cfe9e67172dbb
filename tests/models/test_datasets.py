"""Table 1 records, CSV format and reader errors, eq. (20) scaling."""

from pathlib import Path

import numpy as np
import pytest

from annfw.errors import InputError
from annfw.models import datasets as ds
from tests.conftest import annfw
from tests.models.synth import pid_loop


@pytest.fixture(scope="module")
def records():
    return ds.generate(pid_loop, names=("train", "sine"))


def test_record_lengths_and_sampling(records):
    for name, rec in records.items():
        assert len(rec) == ds.TABLE1[name][0]
        assert rec.sample_time_s == 0.032
        np.testing.assert_allclose(np.diff(rec.t), 0.032)
    assert records["train"].t[-1] + 0.032 == pytest.approx(63.42, abs=0.01)


def test_seed_determinism():
    a = ds.generate(pid_loop, names=("validation",))["validation"]
    b = ds.generate(pid_loop, names=("validation",))["validation"]
    c = ds.generate(pid_loop, seed=ds.SEED + 1, names=("validation",))["validation"]
    np.testing.assert_array_equal(a.r, b.r)
    assert not np.array_equal(a.r, c.r)


def test_training_steps_cover_test_range(records):
    tr = records["train"]
    assert tr.r.max() == pytest.approx(35.0) and tr.r.min() == pytest.approx(-35.0)
    assert np.abs(records["sine"].r).max() < 35.0


def test_csv_roundtrip(tmp_path, records):
    p = tmp_path / "sine.csv"
    ds.write_record(records["sine"], p)
    text = p.read_text().splitlines()
    assert "# sample_time_s=0.032" in text
    assert "time_s,r_deg,y_deg" in text
    back = ds.read_record(p)
    assert back.sample_time_s == 0.032
    np.testing.assert_allclose(back.r, records["sine"].r, atol=1e-6)
    np.testing.assert_allclose(back.y, records["sine"].y, atol=1e-6)


def _write(tmp_path: Path, body: str) -> Path:
    p = tmp_path / "user.csv"
    p.write_text(body)
    return p


GOOD_HEAD = "# sample_time_s=0.032\ntime_s,r_deg,y_deg\n"


def _rows(n=12, dt=0.032):
    return "".join(f"{k * dt:.3f},{k},{k}\n" for k in range(n))


def test_reader_accepts_user_file(tmp_path):
    rec = ds.read_record(_write(tmp_path, "# my rack\n" + GOOD_HEAD + _rows()))
    assert len(rec) == 12


def test_reader_errors_name_file_line_column(tmp_path):
    body = GOOD_HEAD + _rows(5) + "0.160,abc,1\n" + _rows(12)[0:0]
    p = _write(tmp_path, body)
    with pytest.raises(InputError) as e:
        ds.read_record(p)
    msg = str(e.value)
    assert str(p) in msg and "line 8" in msg and "column 2 (r_deg)" in msg


@pytest.mark.parametrize("body, needle", [
    ("time_s,r_deg,y_deg\n" + _rows(), "sample_time_s"),
    ("# sample_time_s=0.032\ntime,r,y\n" + _rows(), "header"),
    (GOOD_HEAD + _rows(3), "at least"),
    (GOOD_HEAD + _rows(12, dt=0.05), "uniform sampling"),
    (GOOD_HEAD + "0,1\n" + _rows(12), "expected 3 values"),
    ("# sample_time_s=fast\ntime_s,r_deg,y_deg\n" + _rows(), "positive number"),
])
def test_reader_rejects(tmp_path, body, needle):
    with pytest.raises(InputError, match=needle):
        ds.read_record(_write(tmp_path, body))


def test_scaling_from_training_only(records):
    rg = ds.scaling_ranges(records["train"])
    s = ds.scaled(records["train"], rg)
    assert s["r"].min() == pytest.approx(-1.0) and s["r"].max() == pytest.approx(1.0)
    assert s["y"].min() == pytest.approx(-1.0) and s["y"].max() == pytest.approx(1.0)
    other = ds.scaled(records["sine"], rg)   # same ranges, so inside but not spanning [-1, 1]
    assert np.abs(other["r"]).max() < 1.0
    np.testing.assert_allclose(rg["r"].unscale(other["r"]), records["sine"].r)


def test_shipped_records_match_table1():
    if not (ds.DATA_DIR / "eps_train.csv").exists():
        pytest.skip("records not generated")
    recs = ds.read_all()
    for name, rec in recs.items():
        assert len(rec) == ds.TABLE1[name][0]
        assert rec.sample_time_s == 0.032
        assert rec.meta.get("seed") == str(ds.SEED)


def test_rack_loops_of_the_variants():
    from annfw.models.calibrate import RATE_VARIANT_RATE_DPS

    r = np.r_[np.zeros(40), np.full(400, 10.0)]
    y = ds.rack_loop("rate-variant")(r)
    # the reference ramps at 39.7 deg/s, so the rack cannot be ahead of the ramp (plus its lag), and it gets there
    t = np.arange(len(r)) * ds.LOOP_TIME_S - 40 * ds.LOOP_TIME_S
    assert np.all(y <= np.maximum(t, 0.0) * RATE_VARIANT_RATE_DPS + 0.5) and y[-1] > 9.5
    # the lag variant: another loop (its PID limited, the reference not), and +10 deg is inside what it holds
    y_lag = ds.rack_loop("lag-variant")(r)
    assert not np.array_equal(y_lag, y) and y_lag[-1] > 9.0
    np.testing.assert_array_equal(ds.rack_loop("shipped")(r), ds.default_loop()(r))
    with pytest.raises(ValueError, match="rack must be one of"):
        ds.rack_loop("nope")


def test_cli_data_from_a_variant_rack(tmp_path):
    res = annfw("train", "data", "--rack", "rate-variant", "--out", tmp_path)
    assert res.returncode == 0, res.stderr
    rec = ds.read_record(tmp_path / "eps_train.csv")
    assert "rate-variant" in rec.meta["source"] and len(rec) == ds.TABLE1["train"][0]
