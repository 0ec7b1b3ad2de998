"""The peer patterns draw exactly what their layout says (detected in the framebuffer at 1:1)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from spiralpos.errors import ConfigError, PatternFileError
from spiralpos.pattern import Screen
from spiralpos.peers.patterns import CharucoDesign, PeerPattern, TagGridDesign, load_peer_pattern, peer_preset


@pytest.fixture(scope="module")
def tags():
    return peer_preset("apriltag")


@pytest.fixture(scope="module")
def board():
    return peer_preset("charuco")


def test_framebuffers_are_exact_and_fill_the_screen(tags, board):
    for pat in (tags, board):
        fb = pat.framebuffer
        assert fb.shape == (pat.screen.height_px, pat.screen.width_px)
        assert fb.dtype == np.uint8
        assert set(np.unique(fb)) == {0, 255}
    # sized for the default view: ids used up as far as the family allows
    assert tags.grid_shape == (32, 18) and len(tags.tag_corners_mm) == 576
    assert board.grid_shape == (56, 32) and len(board.charuco_corners_mm) == 55 * 31


def _saved(pat, tmp_path_factory):
    """(framebuffer as read back from pattern.png, layout dict from pattern.json)."""
    import cv2

    js = pat.save(tmp_path_factory.mktemp(pat.kind))
    d = json.loads(js.read_text())
    return cv2.imread(str(js.parent / d["png"]), cv2.IMREAD_GRAYSCALE), d


def test_every_tag_is_detected_at_the_corners_its_json_says(tags, tmp_path_factory):
    import pupil_apriltags

    png, d = _saved(tags, tmp_path_factory)
    layout = {t["id"]: np.asarray(t["corners_mm"]) for t in d["tags"]}
    det = pupil_apriltags.Detector(families="tag36h11", nthreads=1, quad_decimate=1.0, refine_edges=0)
    found = det.detect(np.ascontiguousarray(png))
    ids = sorted(f.tag_id for f in found)
    assert ids == sorted(layout) and len(ids) == 576
    p = d["screen"]["pitch_mm"]
    worst = max(float(np.abs(np.asarray(f.corners) - layout[f.tag_id] / p).max()) for f in found)
    # pupil-apriltags reports corners with the origin at the top-left pixel corner: the
    # layout (in LCD px) is reproduced to well below a pixel, in the stated order
    assert worst < 0.01


def test_every_charuco_corner_is_detected_where_its_json_says(board, tmp_path_factory):
    import cv2

    png, d = _saved(board, tmp_path_factory)
    xy = np.array([c["xy_mm"] for c in sorted(d["charuco_corners"], key=lambda c: c["id"])])
    markers = {t["id"]: np.asarray(t["corners_mm"]) for t in d["tags"]}
    det = cv2.aruco.CharucoDetector(board.cv_board())
    corners, ids, mcorners, mids = det.detectBoard(png)
    assert ids is not None and len(ids) == len(xy) == 1705
    assert len(mids) == len(markers) == 896
    p = d["screen"]["pitch_mm"]
    # OpenCV puts pixel centres at integers: +0.5 to the project's convention
    err = corners.reshape(-1, 2) + 0.5 - xy[ids.ravel()] / p
    assert np.abs(err).max() < 0.01
    merr = [np.abs(c.reshape(-1, 2) + 0.5 - markers[int(i)] / p).max() for c, i in zip(mcorners, mids.ravel())]
    # unrefined marker corners are contour pixels (half a pixel inside the edge): the
    # layout is right to the pixel; the pose uses the ChArUco corners above, not these
    assert max(merr) <= 0.5 + 1e-9


def test_layout_is_in_screen_mm_on_lcd_pixel_boundaries(tags, board):
    p = tags.screen.pitch_mm
    for pat in (tags, board):
        pts = np.concatenate([*pat.tag_corners_mm.values(), pat.charuco_corners_mm])
        assert np.all(pts >= 0)
        assert np.all(pts[:, 0] <= pat.screen.width_mm) and np.all(pts[:, 1] <= pat.screen.height_mm)
        assert np.allclose(pts / p, np.round(pts / p), atol=1e-9)
    # tag 0 top-left black corner is the drawing's origin; tags run row-major
    c0 = tags.tag_corners_mm[0] / p
    assert tuple(c0[1]) == pytest.approx(tags.origin_px)
    assert tags.tag_corners_mm[1][1, 0] - tags.tag_corners_mm[0][1, 0] == pytest.approx(35 * p)
    assert tags.tag_corners_mm[32][1, 1] - tags.tag_corners_mm[0][1, 1] == pytest.approx(35 * p)


def test_save_and_load_round_trip(tmp_path, tags, board):
    import cv2

    for pat in (tags, board):
        js = pat.save(tmp_path / pat.kind)
        d = json.loads(js.read_text())
        assert d["kind"] == pat.kind and len(d["tags"]) == len(pat.tag_corners_mm)
        png = cv2.imread(str(js.parent / d["png"]), cv2.IMREAD_UNCHANGED)
        assert np.array_equal(png, pat.framebuffer)
        back = load_peer_pattern(js.parent)
        assert back == pat
        for k, v in pat.tag_corners_mm.items():
            assert d["tags"][k]["id"] == k
            assert np.allclose(np.asarray(d["tags"][k]["corners_mm"]), v, rtol=0, atol=1e-9)
        if pat.kind == "charuco":
            assert np.allclose([c["xy_mm"] for c in d["charuco_corners"]], pat.charuco_corners_mm, rtol=0, atol=1e-9)


def test_bad_files_and_designs(tmp_path):
    bad = tmp_path / "pattern.json"
    bad.write_text("{not json")
    with pytest.raises(PatternFileError):
        load_peer_pattern(bad)
    bad.write_text(json.dumps({"format": "spiralpos.pattern", "format_version": 1}))
    with pytest.raises(PatternFileError):
        load_peer_pattern(bad)
    with pytest.raises(PatternFileError):
        load_peer_pattern(tmp_path / "missing.json")
    with pytest.raises(ConfigError):  # 64 x 36 tags do not fit in 587 ids
        PeerPattern(Screen(), "apriltag", TagGridDesign(pitch_px=17))
    with pytest.raises(ConfigError):  # the next tag would overlap the white border
        PeerPattern(Screen(), "apriltag", TagGridDesign(cell_px=4, pitch_px=33))
    with pytest.raises(ConfigError):  # 5x5 markers have 7 cells: 15 px is not a whole number of cells
        PeerPattern(Screen(), "charuco", CharucoDesign(marker_px=15))
    with pytest.raises(ConfigError):  # 4600 markers for a 1000-marker dictionary
        PeerPattern(Screen(), "charuco", CharucoDesign(square_px=10, marker_px=7, dictionary="DICT_5X5_1000"))
    with pytest.raises(ConfigError):
        PeerPattern(Screen(), "charuco", TagGridDesign())
    with pytest.raises(ConfigError):
        peer_preset("qr")


def test_presets_follow_the_screen():
    big = Screen(width_px=3840, height_px=2160, pitch_mm=25.4 / 163.18)
    for kind in ("apriltag", "charuco"):
        pat = peer_preset(kind, big)
        assert pat.framebuffer.shape == (2160, 3840)
        n = len(pat.tag_corners_mm)
        assert n <= (587 if kind == "apriltag" else 1000)


def test_the_twin_renders_a_peer_pattern(tags, rng):
    from spiralpos.pose import Pose, screen_to_camera_px
    from spiralpos.twin import CameraModel, SensorModel, Twin

    cam = CameraModel(width_px=160, height_px=128)
    twin = Twin(tags, camera=cam, sensor=SensorModel())
    # centre a small view on the middle of tag 0's top edge: half black, half lit
    c = tags.tag_corners_mm[0]
    pose = Pose(float(c[:2, 0].mean()), float(c[1, 1]), 0.0)
    img = twin.render(pose, rng).clean
    uv = screen_to_camera_px(pose, c[1], cam.shape_hw)
    assert uv[1] == pytest.approx(64.0)
    assert img[:40].mean() > 3 * img[90:].mean()  # lit above the tag, black inside it


@settings(max_examples=30, deadline=None)
@given(st.integers(-2, 6), st.integers(-5, 80), st.one_of(st.none(), st.integers(-1, 40)), st.integers(-3, 600))
def test_any_tag_grid_design_is_drawn_inside_the_screen_or_refused(cell, pitch, cols, first):
    scr = Screen(width_px=400, height_px=240)
    try:
        pat = PeerPattern(scr, "apriltag", TagGridDesign(cell_px=cell, pitch_px=pitch, cols=cols, first_id=first))
    except ConfigError:
        return
    corners = np.concatenate(list(pat.tag_corners_mm.values()))
    assert np.all(corners >= 0)
    assert np.all(corners[:, 0] <= scr.width_mm + 1e-9) and np.all(corners[:, 1] <= scr.height_mm + 1e-9)
    assert max(pat.tag_corners_mm) < 587 and min(pat.tag_corners_mm) == first
    assert (pat.framebuffer == 0).sum() > 0
