"""camera.json: format 2 nests the records; format 1 (flat, spiralpos 0.1.0) still loads."""

from __future__ import annotations

import json
import math
from dataclasses import fields
from pathlib import Path

import pytest
from hypothesis import given, settings, strategies as st

from spiralpos.errors import ConfigError, SpiralposError
from spiralpos.locator import CameraInfo, load_camera
from spiralpos.locator.models.camera import (
    FORMAT_VERSION,
    LatticeOffsets,
    LensModel,
    Projection,
    Readout,
    RotationPrior,
)

FORMAT1 = Path(__file__).resolve().parents[1] / "data" / "camera-format1.json"


def _same(a, b) -> bool:
    """Equal, NaN equal to NaN, through nested tuples."""
    if isinstance(a, tuple) and isinstance(b, tuple):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return a == b


def test_a_format_1_file_loads_every_field_into_its_record():
    # written by spiralpos 0.1.0 (every field flat, format_version 1)
    flat = json.loads(FORMAT1.read_text())["camera"]
    assert json.loads(FORMAT1.read_text())["format_version"] == 1
    cam = load_camera(FORMAT1)
    assert cam.scale_mm_per_px == 0.0052 and cam.scale_tolerance == 0.1 and cam.colour == "mono"
    assert cam.lattice.offset_mm == tuple(flat["lattice_offset_mm"])
    assert math.isnan(cam.lattice.offset_sigma_mm[1]) and cam.lattice.offset_sigma_mm[0] == 3.1e-7
    assert math.isnan(cam.lattice.harmonic_offsets_mm[1][0]) and cam.lattice.harmonic_offsets_mm[0] == (4.4e-3, 2e-7)
    assert cam.lattice.scatter_mm[0] == (1e-6, 2e-6, 3e-6) and math.isnan(cam.lattice.scatter_mm[1][1])
    assert cam.lattice.contrast[0] == (0.15, 0.058, 0.1)
    assert (cam.lens.k1, cam.lens.k2, cam.lens.centre_px) == (1.25e-3, -3e-4, (21.5, -3.25))
    assert cam.lens.centre_sigma_px == 0.4 and cam.lens.covariance == ((4e-12, -3e-12), (-3e-12, 5e-12))
    assert cam.lens.tangential == (1e-4, -2.5e-5) and cam.lens.tangential_sigma == (1e-6, 2e-6)
    assert cam.projection.stretch == (6.9e-5, 4.6e-5) and cam.projection.keystone_per_px == (-1.8e-6, -5.4e-7)
    assert cam.projection.sigma == (3e-7, 3e-7, 8e-10, 9e-10)
    assert cam.readout.rolling_shutter is True
    assert (cam.rotation.rotation_rad, cam.rotation.tolerance_rad) == (-1.25, 0.02)
    assert cam.lens_terms == (1.25e-3, -3e-4, 21.5, -3.25, 6.9e-5, 4.6e-5, -1.8e-6, -5.4e-7, 1e-4, -2.5e-5)


def test_format_2_round_trips_and_nests_the_records(tmp_path):
    cam = load_camera(FORMAT1)
    d = cam.to_dict()
    assert d["format_version"] == FORMAT_VERSION == 2
    assert set(d["camera"]) >= {"lattice", "lens", "projection", "readout", "rotation"}
    assert d["camera"]["lens"]["k1"] == 1.25e-3 and d["camera"]["readout"] == {"rolling_shutter": True}
    assert d["camera"]["lattice"]["offset_sigma_mm"] == [3.1e-7, None]  # NaN as null
    back = load_camera(cam.save(tmp_path / "camera.json"))
    for f in fields(CameraInfo):
        assert _same(getattr(back, f.name), getattr(cam, f.name)) or f.name in ("lattice",), f.name
    for f in fields(LatticeOffsets):
        assert _same(getattr(back.lattice, f.name), getattr(cam.lattice, f.name)), f.name


def test_records_take_dicts_and_refuse_unknown_fields():
    cam = CameraInfo(lens={"k1": 1e-3}, readout={"rolling_shutter": True})
    assert cam.lens == LensModel(k1=1e-3) and cam.readout == Readout(rolling_shutter=True)
    with pytest.raises(ConfigError, match=r"camera.lens"):
        CameraInfo(lens={"distortion_k1": 1e-3})
    with pytest.raises(ConfigError, match=r"camera.projection"):
        CameraInfo(projection=(0.0, 0.0))
    assert CameraInfo(rotation=RotationPrior(rotation_rad=0.5)).rotation.rotation_rad == 0.5
    assert not CameraInfo(projection=Projection()).projected


def test_a_newer_format_and_a_flat_field_in_format_2_are_refused():
    d = CameraInfo().to_dict()
    d["format_version"] = 3
    with pytest.raises(SpiralposError, match="format_version 3"):
        CameraInfo.from_dict(d)
    d = CameraInfo().to_dict()
    d["camera"]["distortion_k1"] = 1e-3  # a format 1 name in a format 2 file
    with pytest.raises(ConfigError, match="distortion_k1"):
        CameraInfo.from_dict(d)


@settings(max_examples=40, deadline=None)
@given(
    st.one_of(
        st.integers(),
        st.floats(allow_nan=True),
        st.text(max_size=5),
        st.none(),
        st.lists(st.floats(allow_nan=True), min_size=3, max_size=4),
        st.lists(st.floats(allow_nan=True), max_size=1),
        st.tuples(st.floats(), st.just(math.inf)),
    )
)
def test_a_bad_record_value_is_one_clear_error(value):
    d = CameraInfo().to_dict()
    d["camera"]["lens"]["centre_px"] = value
    with pytest.raises((ConfigError, SpiralposError)):
        CameraInfo.from_dict(d)
