"""``spiralpos simulate``: one frame with its json, a sweep, clean errors."""

from __future__ import annotations

import csv
import json

import cv2
import numpy as np
import pytest

from spiralpos.cli.main import main
from spiralpos.pattern import load_pattern
from spiralpos.pose import Pose
from spiralpos.presets import RIGS, rig_preset
from spiralpos.twin import Twin, load_frame_json, sweep_poses


@pytest.fixture(scope="module")
def pattern_dir(tmp_path_factory):
    from spiralpos import pattern_preset

    d = tmp_path_factory.mktemp("pat")
    pattern_preset().save(d)
    return d


def test_single_frame_and_its_json(pattern_dir, tmp_path, capsys):
    out = tmp_path / "frame.png"
    rc = main(
        [
            "simulate",
            "--pattern",
            str(pattern_dir / "pattern.json"),
            "--x",
            "30.1",
            "--y",
            "20.2",
            "--theta",
            "0.3",
            "--seed",
            "7",
            "--size",
            "160",
            "128",
            "--clean",
            "--out",
            str(out),
        ]
    )
    assert rc == 0
    line = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert line["seed"] == 7 and line["x_mm"] == 30.1
    img = cv2.imread(str(out), cv2.IMREAD_UNCHANGED)
    assert img.shape == (128, 160) and img.dtype == np.uint8
    pose, d = load_frame_json(tmp_path / "frame.json")
    assert pose == Pose(30.1, 20.2, 0.3, 0.0052) and d["seed"] == 7 and d["rig"] == "paper"
    # the json is enough to re-render the very same frame
    twin = Twin.from_dict(d, load_pattern(pattern_dir))
    again = twin.render(pose, np.random.default_rng(7))
    assert np.array_equal(again.image, img)
    np.testing.assert_array_equal(np.load(tmp_path / "frame.clean.npy"), again.clean)


def test_sweep_writes_frames_and_poses(pattern_dir, tmp_path, capsys):
    rc = main(
        [
            "simulate",
            "--pattern",
            str(pattern_dir),
            "--sweep",
            "5",
            "--seed",
            "3",
            "--size",
            "64",
            "48",
            "--rig",
            "paper-colour",
            "--scale-spread",
            "0.1",
            "--quiet",
            "--out",
            str(tmp_path / "sw"),
        ]
    )
    assert rc == 0
    rows = list(csv.DictReader((tmp_path / "sw" / "poses.csv").read_text().splitlines()))
    assert len(rows) == 5
    for row in rows:
        img = cv2.imread(str(tmp_path / "sw" / row["file"]), cv2.IMREAD_UNCHANGED)
        assert img.shape == (48, 64, 3)
        pose, d = load_frame_json((tmp_path / "sw" / row["file"]).with_suffix(".json"))
        assert pose.x_mm == float(row["x_mm"]) and d["category"] == row["category"]
        assert abs(pose.scale_mm_per_px / 0.0052 - 1) <= 0.1


@pytest.mark.parametrize(
    "argv,needle",
    [
        (["--x", "1", "--y", "2", "--rig", "nope"], "rig"),
        (["--x", "1"], "--x/--y"),
        (["--x", "1", "--y", "2", "--blur-px", "-1"], "camera.blur_sigma_px"),
        (["--x", "1", "--y", "2", "--bit-depth", "9"], "sensor.bit_depth"),
        (["--sweep", "0"], "--sweep"),
        (["--x", "1", "--y", "2", "--rolling-shutter"], "--rolling-shutter"),
        (["--sweep", "2", "--motion", "0.001", "0", "0", "--rolling-shutter"], "--rolling-shutter"),
        (["--x", "1", "--y", "2", "--motion", "0.001", "0", "0", "--exposure-fraction", "0.3"], "--exposure-fraction"),
        (
            ["--x", "1", "--y", "2", "--motion", "0.001", "0", "0", "--rolling-shutter", "--exposure-fraction", "1"],
            "--exposure-fraction",
        ),
        (["--x", "1", "--y", "2", "--motion", "0.001", "0", "0", "--speed-ramp", "0.5"], "--speed-ramp"),
        (
            ["--x", "1", "--y", "2", "--motion", "0.001", "0", "0", "--rolling-shutter", "--speed-ramp", "1"],
            "--speed-ramp",
        ),
    ],
)
def test_bad_arguments_give_one_line_and_exit_2(tmp_path, capsys, argv, needle):
    rc = main(["simulate", *argv, "--size", "16", "16", "--out", str(tmp_path / "f.png")])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and needle in err and len(err.splitlines()) == 1


def test_sweep_poses_cover_centre_edges_corners_and_all_rotations(default_pattern, rng):
    cam = rig_preset("paper").camera
    poses = sweep_poses(default_pattern, cam, 400, rng, scale_spread=0.1)
    cats = {c for _, c in poses}
    assert cats == {"uniform", "centre", "edge", "corner"}
    th = np.array([p.theta_rad for p, _ in poses])
    assert th.min() < -3.0 and th.max() > 3.0
    cx, cy = default_pattern.design.centre_mm
    assert all(np.hypot(p.x_mm - cx, p.y_mm - cy) <= 2.0 for p, c in poses if c == "centre")
    w, h = default_pattern.screen.width_mm, default_pattern.screen.height_mm
    off = [p for p, c in poses if c == "corner" and (p.x_mm < 0 or p.x_mm > w) and (p.y_mm < 0 or p.y_mm > h)]
    assert off  # some corner views have their centre off the screen


def test_every_rig_renders(rng):
    assert set(RIGS) >= {"paper", "paper-colour", "monitor-4k-27", "low-mag", "machine-vision-12bit"}
    import dataclasses

    from spiralpos.presets import pattern_preset

    pat = pattern_preset()  # phone pattern for every rig, small frames: fast
    for name in RIGS:
        rig = rig_preset(name)
        cam = dataclasses.replace(rig.camera, width_px=40, height_px=32)
        twin = Twin(pat, screen=rig.screen_model, camera=cam, sensor=rig.sensor)
        r = twin.render(Pose(30.0, 20.0, 0.2, cam.nominal_scale_mm_per_px), rng)
        assert r.clean.max() < rig.sensor.max_dn  # the preset's exposure does not saturate
        assert r.clean.max() > 0.4 * rig.sensor.max_dn  # nor is it dim
        assert json.dumps(rig.to_dict())


def test_ramped_and_exposed_readout_from_the_cli(pattern_dir, tmp_path, capsys):
    """--exposure-fraction with --speed-ramp: the json's pose is the centre row's mean pose."""
    out = tmp_path / "f.png"
    rc = main(
        [
            "simulate",
            "--pattern",
            str(pattern_dir / "pattern.json"),
            "--x",
            "30.1",
            "--y",
            "20.2",
            "--theta",
            "0.3",
            "--seed",
            "7",
            "--size",
            "64",
            "48",
            "--motion",
            "0.01",
            "0",
            "0",
            "--rolling-shutter",
            "--exposure-fraction",
            "0.5",
            "--speed-ramp",
            "0.6",
            "--out",
            str(out),
        ]
    )
    assert rc == 0
    pose, d = load_frame_json(tmp_path / "f.json")
    assert d["motion"]["exposure_fraction"] == 0.5 and d["motion"]["speed_ramp"] == 0.6
    x0, x1 = d["motion"]["from"]["x_mm"], d["motion"]["to"]["x_mm"]
    assert x1 - x0 == pytest.approx(0.01)
    s = 0.5 - 0.6 / 4 + 0.6 * 0.25 / 12
    assert pose.x_mm == pytest.approx(x0 + s * (x1 - x0), abs=1e-12)
