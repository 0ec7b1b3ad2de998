"""spiralpos goto / track / calibrate-stage on the simulated rig, and their bad input."""

import json

import pytest

from spiralpos.cli.main import main


def _json(capsys):
    out = capsys.readouterr().out.strip().splitlines()
    return json.loads(out[-1])


def test_goto_json_on_the_faulty_sim(capsys):
    assert main(["goto", "40", "20", "--sim", "--faults", "--json", "--locator", "stub"]) == 0
    d = _json(capsys)
    assert d["status"] == "ok" and d["error_um"] <= 0.25
    assert {"x_mm", "y_mm", "iterations", "seconds"} <= set(d)


def test_goto_human_output_says_which_locator(capsys):
    assert main(["goto", "35", "25", "--trace", "--locator", "stub"]) == 0
    out = capsys.readouterr().out
    assert "stub" in out and "iter  0" in out and out.strip().splitlines()[-1].startswith("ok:")


@pytest.mark.parametrize(
    "argv, msg",
    [
        (["goto", "200", "20", "--locator", "stub"], "soft limits"),
        (["goto", "nan", "20"], "finite"),
        (["goto", "40", "inf"], "finite"),
        (["goto", "40", "20", "--daq", "Dev1", "--camera", "0"], "--calibration"),
        (
            ["goto", "40", "20", "--grbl", "/dev/spiralpos-nope", "--camera", "0", "--calibration", "CAL"],
            "can not open serial port",
        ),
        (["goto", "40", "20", "--daq", "Dev1", "--camera", "0", "--calibration", "CAL"], "NI-DAQmx"),
        (["goto", "40", "20", "--sim", "--camera", "0"], "--camera"),
        (["track", "--camera", "not-a-camera"], "not a webcam index"),
        (["track", "--frames", "0"], "--frames"),
    ],
)
def test_bad_input_is_one_line_exit_2(argv, msg, capsys, tmp_path):
    from spiralpos.control import StageCalibration

    cal = tmp_path / "cal.json"
    StageCalibration.nominal((4096.0, 4096.0)).save(cal)
    argv = [str(cal) if a == "CAL" else a for a in argv]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and msg in err and "Traceback" not in err


def test_track_prints_one_line_per_frame(capsys):
    assert main(["track", "--frames", "4", "--locator", "stub"]) == 0
    lines = [ln for ln in capsys.readouterr().out.splitlines() if not ln.startswith("#")]
    assert len(lines) == 4 and all(" ok " in ln for ln in lines)
    assert main(["track", "--frames", "2", "--json", "--locator", "stub"]) == 0
    assert _json(capsys)["status"] == "ok"


def test_calibrate_stage_saves_and_goto_uses_it(tmp_path, capsys):
    out = tmp_path / "cal.json"
    assert main(["calibrate-stage", "--faults", "--out", str(out), "--json", "--locator", "stub"]) == 0
    d = _json(capsys)
    assert d["status"] == "ok" and out.exists()
    assert abs(d["axis_angles_rad"][0] - 0.004) < 2e-4
    assert main(["goto", "30", "30", "--faults", "--calibration", str(out), "--json", "--locator", "stub"]) == 0
    assert _json(capsys)["status"] == "ok"
    # an existing calibration is not overwritten without --force; with it the old one is kept
    before = out.read_bytes()
    assert main(["calibrate-stage", "--faults", "--out", str(out), "--locator", "stub"]) == 2
    assert "exists: not replaced" in capsys.readouterr().err and out.read_bytes() == before
    assert main(["calibrate-stage", "--faults", "--out", str(out), "--locator", "stub", "--force", "--seed", "1"]) == 0
    capsys.readouterr()
    assert (tmp_path / "cal.json.prev").read_bytes() == before


def test_goto_reference_re_establishes_the_counters_first(capsys):
    assert main(["goto", "30", "30", "--reference", "--locator", "stub"]) == 0
    out = capsys.readouterr().out
    assert "counters re-established from 3 fixes: changed by (+0, +0) steps" in out and "ok: at" in out


def test_a_serial_port_that_does_not_answer(tmp_path, capsys):
    import os

    from spiralpos.control import StageCalibration

    cal = tmp_path / "cal.json"
    StageCalibration.nominal((4096.0, 4096.0)).save(cal)
    master, slave = os.openpty()  # a port with nothing behind it
    try:
        argv = ["goto", "40", "20", "--grbl", os.ttyname(slave), "--camera", "0", "--calibration", str(cal)]
        assert main(argv) == 2
    finally:
        os.close(master)
        os.close(slave)
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "no answer from a GRBL controller" in err
