"""spiralpos locate on the command line."""

from __future__ import annotations

import json
import math

import cv2
import numpy as np
import pytest

from spiralpos.cli.main import main
from spiralpos.pose import Pose


def test_locate_json_lines(tmp_path, twin, calibrated_camera, rng, capsys):
    pat_json = twin.pattern.save(tmp_path / "pat")
    cam_json = calibrated_camera.save(tmp_path / "camera.json")
    pose = Pose(30.1, 20.2, 0.3, 0.0052)
    cv2.imwrite(str(tmp_path / "f.png"), twin.render(pose, rng).image)
    cv2.imwrite(str(tmp_path / "black.png"), np.zeros((300, 400), np.uint8))
    rc = main(
        [
            "locate",
            str(tmp_path / "f.png"),
            str(tmp_path / "black.png"),
            "--pattern",
            str(pat_json),
            "--camera",
            str(cam_json),
            "--json",
        ]
    )
    assert rc == 0
    lines = [json.loads(s) for s in capsys.readouterr().out.strip().splitlines()]
    assert [d["status"] for d in lines] == ["ok", "no_fix"]
    ok = lines[0]
    for key in (
        "frame",
        "status",
        "reason",
        "x_mm",
        "y_mm",
        "theta_rad",
        "scale_mm_per_px",
        "sigma_x_mm",
        "sigma_y_mm",
        "sigma_theta_rad",
    ):
        assert key in ok
    assert abs(ok["x_mm"] - pose.x_mm) < 1e-5 and abs(ok["y_mm"] - pose.y_mm) < 1e-5
    assert lines[1]["x_mm"] is None and lines[1]["reason"]


def test_unreadable_file_exit_2(tmp_path, twin, capsys):
    pat_json = twin.pattern.save(tmp_path / "pat")
    bad = tmp_path / "bad.png"
    bad.write_text("not an image")
    rc = main(["locate", str(bad), "--pattern", str(pat_json), "--json"])
    assert rc == 2
    captured = capsys.readouterr()
    assert "can not read" in captured.err and "Traceback" not in captured.err
    assert json.loads(captured.out.strip())["status"] == "error"


def _calibration_frames(tmp_path, twin, rng):
    """The pattern's json and three twin frames at known poses, each with its frame.json."""
    pat_json = twin.pattern.save(tmp_path / "pat")
    names = []
    for i, (x, y, th) in enumerate(((30.0, 20.0, 0.4), (60.0, 15.0, -1.2), (50.0, 35.0, 2.5))):
        pose = Pose(x, y, th, 0.0052)
        png = tmp_path / f"c{i}.png"
        cv2.imwrite(str(png), twin.render(pose, rng).image)
        (tmp_path / f"c{i}.json").write_text(
            json.dumps({"format": "spiralpos.frame", "format_version": 1, "pose": pose.to_dict()})
        )
        names.append(str(png))
    return pat_json, names


def test_calibrate_writes_camera_json(tmp_path, twin, rng, capsys):
    from spiralpos.locator import load_camera

    pat_json, names = _calibration_frames(tmp_path, twin, rng)
    out = tmp_path / "camera.json"
    rc = main(["locate", *names, "--pattern", str(pat_json), "--calibrate", str(out)])
    assert rc == 0 and out.exists()
    cam = load_camera(out)
    assert abs(cam.lattice.offset_mm[0] + 8.8e-3) < 0.5e-3  # the mono stripes' centroid offset
    assert (cam.lens.k1, cam.lens.k2) == (0.0, 0.0)  # the default twin's lens has none
    assert "no lens distortion seen" in capsys.readouterr().out


def test_calibrate_with_a_rolling_shutter(tmp_path, twin, rng, capsys):
    """--rolling-shutter writes it into camera.json, and locate then says how far the image
    moved during the readout (a still frame: about none)."""
    from spiralpos.locator import load_camera

    pat_json, names = _calibration_frames(tmp_path, twin, rng)
    out = tmp_path / "camera.json"
    assert main(["locate", *names, "--pattern", str(pat_json), "--calibrate", str(out), "--rolling-shutter"]) == 0
    assert "rolling shutter" in capsys.readouterr().out
    assert load_camera(out).readout.rolling_shutter is True
    assert main(["locate", names[0], "--pattern", str(pat_json), "--camera", str(out), "--json"]) == 0
    line = json.loads(capsys.readouterr().out.strip())
    assert line["status"] == "ok" and math.hypot(*line["diagnostics"]["readout_motion_px"]) < 0.01
    # without --calibrate the flag is an error line, exit 2
    assert main(["locate", names[0], "--pattern", str(pat_json), "--rolling-shutter"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--rolling-shutter" in err[0] and "--calibrate" in err[0]


@pytest.mark.parametrize("exposure", [0.0, 0.4])
def test_a_rolling_shutter_frame_from_simulate(tmp_path, twin, calibrated_camera, capsys, exposure):
    """spiralpos simulate --motion ... --rolling-shutter [--exposure-fraction 0.4], located
    with a rolling-shutter camera.json: the centre row's pose, and the move during the readout
    read (0.1 px along x; with the rows exposed over 0.4 of it, 0.06 px during the readout)."""
    from dataclasses import replace

    from spiralpos.twin import load_frame_json

    from locator_views import image_motion_px

    pat_json = twin.pattern.save(tmp_path / "pat")
    cam_json = replace(calibrated_camera, readout=replace(calibrated_camera.readout, rolling_shutter=True)).save(
        tmp_path / "camera.json"
    )
    f = tmp_path / "f.png"
    assert (
        main(
            [
                "simulate",
                "--pattern",
                str(pat_json),
                "--x",
                "41",
                "--y",
                "23",
                "--theta",
                "0.4",
                "--seed",
                "3",
                "--motion",
                "0.00052",
                "0",
                "0",
                "--rolling-shutter",
                "--exposure-fraction",
                str(exposure),
                "--out",
                str(f),
            ]
        )
        == 0
    )
    truth, _ = load_frame_json(tmp_path / "f.json")
    capsys.readouterr()
    assert main(["locate", str(f), "--pattern", str(pat_json), "--camera", str(cam_json), "--json"]) == 0
    line = json.loads(capsys.readouterr().out.strip())
    assert line["status"] == "ok", line["reason"]
    assert (
        max(abs(line["x_mm"] - truth.x_mm) / line["sigma_x_mm"], abs(line["y_mm"] - truth.y_mm) / line["sigma_y_mm"])
        < 3
    )
    moved = image_motion_px(Pose(41.0, 23.0, 0.4, 0.0052), Pose(41.00052, 23.0, 0.4, 0.0052), (1024, 1280))
    np.testing.assert_allclose(line["diagnostics"]["readout_motion_px"], (1.0 - exposure) * moved, atol=4e-3)


def test_calibrate_fits_the_lens_distortion_unless_told_not_to(tmp_path, twin, rng, capsys):
    from dataclasses import replace

    from spiralpos.locator import load_camera
    from spiralpos.twin import Twin

    bent = Twin(twin.pattern, twin.screen, replace(twin.camera, k1=1e-3), twin.sensor)
    pat_json, names = _calibration_frames(tmp_path, bent, rng)
    out = tmp_path / "camera.json"
    assert main(["locate", *names, "--pattern", str(pat_json), "--calibrate", str(out)]) == 0
    said = capsys.readouterr().out
    assert float(said.split("k1 = ")[1].split(",")[0]) == pytest.approx(1e-3, abs=3e-5)
    assert "tilt not fitted (fewer than 6 frames)" in said
    assert abs(load_camera(out).lens.k1 - 1e-3) < 3e-5
    assert main(["locate", *names, "--pattern", str(pat_json), "--calibrate", str(out), "--no-distortion"]) == 0
    assert load_camera(out).lens.k1 == 0.0
    capsys.readouterr()
    # without --calibrate the flag is an error line, exit 2
    assert main(["locate", names[0], "--pattern", str(pat_json), "--no-distortion"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--calibrate" in err[0]


def test_calibrate_with_the_screen_response_then_locate_polishes(tmp_path, twin, rng, capsys):
    from spiralpos.locator import load_camera

    pat_json, names = _calibration_frames(tmp_path, twin, rng)
    out = tmp_path / "camera.json"
    rc = main(
        [
            "locate",
            *names,
            "--pattern",
            str(pat_json),
            "--calibrate",
            str(out),
            "--screen-response",
            "--response-step",
            "8",
        ]
    )
    assert rc == 0
    cam = load_camera(out)
    w = [s[2] for s in cam.screen_response.stripes_pitch]
    assert abs(w[0] - 0.9) < 5e-3 and w[1] == 1.0 and abs(w[2] - 0.7) < 5e-3  # the mono sensor's weights
    pose = Pose(41.0, 27.0, 1.0, 0.0052)
    png = tmp_path / "f.png"
    cv2.imwrite(str(png), twin.render(pose, rng).image)
    capsys.readouterr()
    assert main(["locate", str(png), "--pattern", str(pat_json), "--camera", str(out), "--json"]) == 0
    line = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert line["status"] == "ok" and line["source"] == "model", line["diagnostics"]["polish"]
    assert abs(line["x_mm"] - pose.x_mm) < 5 * line["sigma_x_mm"] and line["sigma_x_mm"] < 2e-6
    # a bad step is one clear error line, exit 2
    assert (
        main(
            [
                "locate",
                *names,
                "--pattern",
                str(pat_json),
                "--calibrate",
                str(out),
                "--screen-response",
                "--response-step",
                "0",
            ]
        )
        == 2
    )
    capsys.readouterr()
    # the vignetting is a part of the screen response
    assert main(["locate", *names, "--pattern", str(pat_json), "--calibrate", str(out), "--no-vignetting"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--screen-response" in err[0]


def test_the_text_line_gives_each_sigma_in_its_unit(tmp_path, twin, calibrated_camera, rng, capsys):
    # uncalibrated the sigma is micrometres (the lattice offset unknown), calibrated nanometres
    pat_json = twin.pattern.save(tmp_path / "pat")
    cam_json = calibrated_camera.save(tmp_path / "camera.json")
    cv2.imwrite(str(tmp_path / "f.png"), twin.render(Pose(30.1, 20.2, 0.3, 0.0052), rng).image)
    assert main(["locate", str(tmp_path / "f.png"), "--pattern", str(pat_json)]) == 0
    plain = capsys.readouterr().out
    assert main(["locate", str(tmp_path / "f.png"), "--pattern", str(pat_json), "--camera", str(cam_json)]) == 0
    calibrated = capsys.readouterr().out
    assert ": ok " in plain and " um, " in plain and " um)" in plain, plain
    assert ": ok " in calibrated and " nm, " in calibrated and " nm)" in calibrated, calibrated
