"""The nuisance models of real cameras and screens (issue 26 item 1): each off by default,
seeded, acting where it should, recorded in frame.json, and refused with one line when its
strength is not one."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import example, given, settings, strategies as st

from spiralpos.errors import ConfigError
from spiralpos.locator import CameraInfo, locate
from spiralpos.pose import Pose
from spiralpos.twin import SensorModel, Twin
from spiralpos.twin.nuisances import Nuisances, _pillbox

POSE = Pose(33.0, 27.0, 1.1, 0.0052)


@pytest.fixture(scope="module")
def small_twin(default_pattern):
    from spiralpos.twin import CameraModel

    return Twin(default_pattern, camera=CameraModel(width_px=320, height_px=256))


def test_off_by_default_and_the_same_sensor_noise(small_twin):
    a = small_twin.render(POSE, np.random.default_rng(1)).image
    b = small_twin.render(POSE, np.random.default_rng(1), nuisances=Nuisances()).image
    assert np.array_equal(a, b) and Nuisances().active == ()
    # dust placed by its own seed: the render's generator is untouched, so away from the
    # shadows the frame is the clean one, pixel for pixel
    d = small_twin.render(POSE, np.random.default_rng(1), nuisances=Nuisances(dust=1, dust_radius_px=4.0, seed=7))
    diff = d.image.astype(int) - a.astype(int)
    assert 0 < np.count_nonzero(diff) < 0.05 * diff.size
    assert diff.min() < -10  # a shadow, at most dust_depth of the light
    again = small_twin.render(POSE, np.random.default_rng(1), nuisances=Nuisances(dust=1, dust_radius_px=4.0, seed=7))
    assert np.array_equal(again.image, d.image)


def test_flicker_bands_follow_the_rows(small_twin):
    clean = small_twin.render(POSE, np.random.default_rng(2)).clean
    r = small_twin.render(
        POSE, np.random.default_rng(2), nuisances=Nuisances(flicker_depth=0.2, flicker_period_rows=64)
    )
    ratio = r.clean.mean(axis=1) / clean.mean(axis=1)
    rows = np.arange(clean.shape[0]) + 0.5
    expected = 1.0 - 0.2 * 0.5 * (1.0 + np.cos(2 * math.pi * rows / 64))
    # the clean frame's offset (dark level) dilutes the modulation a little
    assert np.corrcoef(ratio, expected)[0, 1] > 0.99 and ratio.min() < 0.85


def test_a_pillbox_is_a_disk_of_unit_sum():
    k = _pillbox(3.0)
    assert k.sum() == pytest.approx(1.0) and k.shape == (9, 9)
    assert np.count_nonzero(k > 0.5 * k.max()) == pytest.approx(math.pi * 9, rel=0.15)
    tiny = _pillbox(0.01)
    assert tiny.max() == 1.0 and tiny.sum() == 1.0  # smaller than the supersampling: no blur


def test_in_camera_processing_keeps_the_frame_s_kind():
    rng = np.random.default_rng(3)
    vv, uu = np.mgrid[0:64, 0:80]
    # a smooth scene and 3 DN of sensor noise, as a webcam's frame
    f8 = np.clip(120 + 40 * np.sin(uu / 9.0) * np.cos(vv / 7.0) + rng.normal(0, 3, (64, 80)), 0, 255).astype(np.uint8)
    for nz in (
        Nuisances(jpeg_quality=50),
        Nuisances(denoise_px=1.0),
        Nuisances(sharpen_amount=1.0),
        Nuisances(tone_gamma=2.2),
    ):
        out = nz.in_camera(f8, 8)
        assert out.dtype == np.uint8 and out.shape == f8.shape and not np.array_equal(out, f8), nz.active
    # JPEG removes the fine noise: the high-frequency energy falls
    hf = lambda x: float(np.abs(np.diff(x.astype(float), axis=1)).mean())  # noqa: E731
    assert hf(Nuisances(jpeg_quality=30).in_camera(f8, 8)) < 0.7 * hf(f8)
    f12 = rng.integers(0, 4096, (32, 40)).astype(np.uint16)
    msb = Nuisances(msb_aligned=True).in_camera(f12, 12)
    assert msb.dtype == np.uint16 and np.all(msb % 16 == 0) and np.array_equal(msb >> 4, f12)
    with pytest.raises(ConfigError, match="8-bit"):
        Nuisances(jpeg_quality=80).in_camera(f12, 12)
    with pytest.raises(ConfigError, match="9 to 15 bits"):
        Nuisances(msb_aligned=True).in_camera(f8, 8)


def test_twice_the_exposure_msb_aligned_is_told_to_lower_it(default_pattern):
    # the 12-bit case, through the twin's own sensor this time
    twin = Twin(default_pattern, sensor=SensorModel(bit_depth=12))
    r = twin.render(POSE, np.random.default_rng(4), nuisances=Nuisances(exposure=2.0, msb_aligned=True))
    assert r.image.dtype == np.uint16 and r.image.max() == 65520
    fix = locate(r.image, default_pattern, CameraInfo(scale_mm_per_px=0.0052))
    assert not fix.ok and "lower the exposure" in fix.reason, fix.reason


def test_frame_json_records_the_nuisances(small_twin, tmp_path):
    nz = Nuisances(jpeg_quality=70, reflection_radius_px=20.0, seed=5)
    r = small_twin.render(POSE, np.random.default_rng(5), nuisances=nz)
    js = json.loads(r.save(tmp_path / "f.png").read_text())
    assert js["nuisances"]["jpeg_quality"] == 70 and js["nuisances"]["seed"] == 5
    assert Nuisances(**js["nuisances"]) == nz


def test_simulate_takes_them(spiralpos_cli, tmp_path):
    out = tmp_path / "f.png"
    r = spiralpos_cli(
        "simulate",
        "--x",
        "33",
        "--y",
        "27",
        "--size",
        "320",
        "256",
        "--seed",
        "1",
        "--jpeg",
        "70",
        "--flicker",
        "0.05",
        "100",
        "--out",
        out,
    )
    assert r.returncode == 0, r.stderr
    js = json.loads(out.with_suffix(".json").read_text())
    assert js["nuisances"]["jpeg_quality"] == 70 and js["nuisances"]["flicker_depth"] == 0.05
    bad = spiralpos_cli("simulate", "--x", "33", "--y", "27", "--jpeg", "101", "--out", tmp_path / "g.png")
    assert bad.returncode == 2 and "jpeg_quality" in bad.stderr and "Traceback" not in bad.stderr


@settings(max_examples=50, deadline=None)
@example("dust", math.nan)
@example("jpeg_quality", math.inf)
@example("hairs", 2.5)
@given(
    st.sampled_from(
        [
            "exposure",
            "defocus_pillbox_px",
            "flicker_depth",
            "dust",
            "jpeg_quality",
            "tone_gamma",
            "denoise_px",
            "reflection_level",
            "msb_aligned",
        ]
    ),
    st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(-(10**6), 10**6), st.text(max_size=3)),
)
def test_a_bad_strength_is_one_clear_error(field, value):
    try:
        nz = Nuisances(**{field: value})
    except ConfigError as exc:
        assert f"nuisances.{field}" in str(exc)
        return
    # accepted: then it is a number in its range (or the flag a bool)
    v = getattr(nz, field)
    assert isinstance(v, (bool, int, float)) and (isinstance(v, bool) or math.isfinite(v))
