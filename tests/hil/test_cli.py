"""``annfw hil`` against the C test target as the simulated target."""

from __future__ import annotations

import json

import cantools

from annfw.cli import main

REF = "tests.hil.test_link_serial:AppModel"
KEYS = {"steps", "mismatches", "frames_sent", "frames_received", "crc_errors", "timeouts",
        "retries", "lost_frames"}


def _json(capsys) -> dict:
    return json.loads(capsys.readouterr().out.strip().splitlines()[-1])


def test_identity_mismatch_is_refused_without_force(c_target, capsys) -> None:
    rc = main(["hil", "--sim", "--target-cmd", f"{c_target} serve", "--mode", "pil", "--json"])
    assert rc == 1
    assert "board sha256" in _json(capsys)["error"]


def test_pil_over_pty_with_faults_and_recording(c_target, capsys, tmp_path) -> None:
    rc = main(["hil", "--sim", "--target-cmd", f"{c_target} serve", "--force", "--mode", "pil",
               "--steps", "400", "--reference", REF, "--fault-rate", "1e-3", "--seed", "2",
               "--timeout", "0.05", "--retries", "8", "--record", str(tmp_path), "--json"])
    out = _json(capsys)
    assert rc == 0, out
    assert KEYS <= set(out)
    assert out["steps"] == 400 and out["mismatches"] == 0 and out["undetected"] == 0
    rows = (tmp_path / "session.csv").read_text().splitlines()
    assert rows[0].startswith("step,in0 [raw]") and len(rows) == 401
    meta = json.loads((tmp_path / "session.json").read_text())
    assert meta["status"] == "complete" and meta["link"]["frames_sent"] >= 400


def test_pil_over_slcan_with_asc_log_and_dbc(c_target, capsys, tmp_path) -> None:
    dbc = tmp_path / "annfw.dbc"
    rc = main(["hil", "--sim", "--transport", "can", "--target-cmd", f"{c_target} serve", "--force",
               "--mode", "pil", "--steps", "100", "--reference", REF, "--record", str(tmp_path),
               "--write-dbc", str(dbc), "--json"])
    out = _json(capsys)
    assert rc == 0 and out["mismatches"] == 0 and out["steps"] == 100
    assert (tmp_path / "session.asc").stat().st_size > 0 and (tmp_path / "session.blf").exists()
    assert cantools.database.load_file(str(dbc)).get_message_by_name("PARAM_SET").length == 7


def test_stream_over_virtual_can(c_target, capsys, tmp_path) -> None:
    rc = main(["hil", "--sim", "--transport", "can", "--can-mode", "virtual", "--target-cmd",
               f"{c_target} serve", "--force", "--mode", "stream", "--seconds", "0.5",
               "--record", str(tmp_path), "--json"])
    out = _json(capsys)
    assert rc == 0 and out["telemetry"] >= 20
    assert (tmp_path / "session.csv").read_text().startswith("tick,t [s],v0 [raw]")


def test_probe_and_bad_arguments(c_target, capsys) -> None:
    assert main(["hil", "--sim", "--target-cmd", f"{c_target} serve", "--force", "--json"]) == 0
    out = _json(capsys)
    assert out["identity"]["fw_version"] == "test-1.0" and out["status"]["mode"] == 0
    assert main(["hil", "--mode", "pil"]) == 2  # no link given
    assert main(["hil", "--sim", "--mode", "probe"]) == 2  # the simulated drive: pil or stream


def test_pil_over_socketcand(c_target, capsys) -> None:
    rc = main(["hil", "--sim", "--transport", "can", "--can-mode", "socketcand", "--target-cmd",
               f"{c_target} serve", "--force", "--mode", "pil", "--steps", "200", "--reference", REF,
               "--json"])
    out = _json(capsys)
    assert rc == 0 and out["steps"] == 200 and out["mismatches"] == 0


def test_sim_drive_pil_closed_loop(capsys, tmp_path, monkeypatch) -> None:
    """--sim alone: the generated composed drive of the board, in closed loop with the rack.

    Run from a directory outside the repository: the default board is the installed package's."""
    monkeypatch.chdir(tmp_path)
    plot = tmp_path / "pil.png"
    ref = tmp_path / "ref.csv"
    ref.write_text("time_s,r_deg\n0,0\n0.05,5\n0.3,5\n")
    rc = main(["hil", "--sim", "--mode", "pil", "--scenario", f"csv:{ref}", "--settle", "0.2",
               "--record", str(tmp_path), "--json", "--plot", str(plot)])
    out = _json(capsys)
    assert rc == 0, out
    assert out["mismatches"] == 0 and out["steps"] == 200 and out["events"] == 1000
    assert KEYS <= set(out) and "rms_error_deg" in out and "lag_s" in out
    rows = (tmp_path / "session.csv").read_text().splitlines()
    assert rows[0].startswith("step,ref [deg],steer [deg]") and len(rows) == 201
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        return
    assert plot.stat().st_size > 0


def test_sim_drive_pil_over_slcan_across_processes(capsys, tmp_path) -> None:
    ref = tmp_path / "ref.csv"
    ref.write_text("time_s,r_deg\n0,0\n0.05,3\n0.15,3\n")
    rc = main(["hil", "--sim", "--transport", "can", "--can-mode", "slcan", "--mode", "pil",
               "--scenario", f"csv:{ref}", "--settle", "0.1", "--fault-rate", "0.002", "--seed", "4",
               "--timeout", "0.05", "--retries", "8", "--record", str(tmp_path), "--json"])
    out = _json(capsys)
    assert rc == 0, out
    assert out["steps"] == 100 and out["mismatches"] == 0 and out["undetected"] == 0
    assert out["faults_injected"] > 0
    assert (tmp_path / "session.asc").stat().st_size > 0


def test_sim_drive_stream_mode(capsys, tmp_path) -> None:
    """The simulated drive runs its own 400 Hz loop against its rack; the harness streams."""
    ref = tmp_path / "ref.csv"
    ref.write_text("time_s,r_deg\n0,0\n0.05,4\n0.3,4\n")
    rc = main(["hil", "--sim", "--mode", "stream", "--scenario", f"csv:{ref}", "--settle", "0.2",
               "--record", str(tmp_path), "--json"])
    out = _json(capsys)
    assert rc == 0, out
    assert out["mode"] == "stream" and out["telemetry"] >= 20
    assert out["lost_frames"] == 0 and out["crc_errors"] == 0 and out["undetected"] == 0
    header, *rows = (tmp_path / "session.csv").read_text().splitlines()
    assert header.startswith("tick,t [s],steer_encoder [raw],u [raw],state [raw]")
    assert len(rows) == out["telemetry"]
