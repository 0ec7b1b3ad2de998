"""The compiled kernels compute what the NumPy code they replace computes."""

import numpy as np
import pytest

from spiralpos.locator.kernels import spiral as kernels
from spiralpos.locator.spiral_fit import model_residuals, model_residuals_numpy, robust_cost


def _points(pattern, rng, n=20000):
    w, h = pattern.screen.width_mm, pattern.screen.height_mm
    cx, cy = pattern.design.centre_mm
    edge = np.array([[cx, cy], [0.0, 0.0], [w, h], [0.0, h], [w, 0.0], [-1.0, cy], [cx, h + 1.0]])
    return np.concatenate(
        [
            rng.uniform([-2.0, -2.0], [w + 2.0, h + 2.0], (n, 2)),
            np.array([cx, cy]) + rng.normal(0.0, 1.5, (n // 4, 2)),
            edge,
        ]
    )


def test_residuals_match_numpy(default_pattern):
    rng = np.random.default_rng(11)
    pts = _points(default_pattern, rng)
    width = default_pattern.design.line_width_px * default_pattern.screen.pitch_mm * 1.1
    e, g, kind = model_residuals(default_pattern, pts, width)
    e0, g0, kind0 = model_residuals_numpy(default_pattern, pts, width)
    assert e.shape == e0.shape and g.shape == g0.shape
    np.testing.assert_array_equal(kind, kind0)
    np.testing.assert_allclose(e, e0, rtol=0, atol=1e-12)
    np.testing.assert_allclose(g, g0, rtol=0, atol=1e-12)
    # (..., 2) inputs keep their shape
    e2, _, _ = model_residuals(default_pattern, pts[:600].reshape(20, 30, 2), width, gradient=False)
    np.testing.assert_allclose(e2, e0[:600].reshape(20, 30), rtol=0, atol=1e-12)


def test_grid_costs_match_numpy(default_pattern):
    rng = np.random.default_rng(12)
    width = default_pattern.design.line_width_px * default_pattern.screen.pitch_mm
    cx, cy = default_pattern.design.centre_mm
    cand = np.array([cx + 10.0, cy - 4.0]) + rng.normal(0.0, 0.3, (50, 2))
    dlt = rng.normal(0.0, 2.0, (80, 2))
    cost = kernels.grid_costs(cand, dlt, 0.25 * width, *kernels.model_params(default_pattern, width))
    e0, _, _ = model_residuals_numpy(default_pattern, cand[:, None, :] + dlt[None, :, :], width, gradient=False)
    np.testing.assert_allclose(cost, robust_cost(e0, 0.25 * width), rtol=1e-12, atol=1e-9)


def test_front_end_percentiles_and_noise_floor_are_numpy_exact():
    from spiralpos.locator.frontend import _noise_floor, _percentiles

    rng = np.random.default_rng(14)
    arrays = [
        rng.normal(100.0, 30.0, (256, 320)).astype(np.float32),
        rng.integers(0, 4, (199, 257)).astype(np.float32),  # many ties
        np.full((128, 128), 7.0, np.float32),
        rng.normal(0.0, 1.0, (30, 40)).astype(np.float32),  # small: numpy itself
        rng.normal(50.0, 9.0, (341, 426)).astype(np.float32),  # the rig's decimated frame
        rng.normal(5.0, 1.0, (2, 3)).astype(np.float32),
    ]
    for a in arrays:
        np.testing.assert_array_equal(_percentiles(a, (2.0, 97.0)), np.percentile(a, [2.0, 97.0]))
        d = a[1:, 1:] - a[:-1, 1:] - a[1:, :-1] + a[:-1, :-1]
        assert _noise_floor(a) == float(np.median(np.abs(d[::4, ::4]))) / 0.6745 / 2.0 + 1e-3


def test_grid_best_is_the_argmin_of_the_full_grid(default_pattern):
    rng = np.random.default_rng(15)
    width = default_pattern.design.line_width_px * default_pattern.screen.pitch_mm
    cx, cy = default_pattern.design.centre_mm
    prm = kernels.model_params(default_pattern, width)
    for trial in range(20):
        cand = np.array([cx + 12.0, cy + 5.0]) + rng.normal(0.0, 0.3, (60, 2))
        if trial % 4 == 0:
            cand[7] = cand[31]  # an exact tie: the first index wins, as np.argmin
        dlt = rng.normal(0.0, 2.0, (80, 2))
        full = kernels.grid_costs(cand, dlt, 0.25 * width, *prm)
        j, cost = kernels.grid_best(cand, dlt, 0.25 * width, int(rng.integers(0, 60)), *prm)
        assert j == int(np.argmin(full))
        assert cost == full[j]


def test_coherence_kernel_matches_numpy_float64(default_pattern):
    des = default_pattern.design
    rng = np.random.default_rng(16)
    q = rng.uniform(0.0, 1280.0, (100, 2))
    w = rng.uniform(1.0, 5.0, 100)
    cent = np.array([640.0, 512.0]) + rng.normal(0.0, 3000.0, (200, 2))
    cent[0] = q[3] + 1.0  # a point within r_min of a candidate: left out
    rmin = des.marker_radius_mm + 0.23
    mag, zr, zi = kernels.coherence(q, w, cent, 0.0052, des.a_mm, des.b, 15.0, rmin)
    # the NumPy expression the kernel replaces
    d = q[None, :, :] - cent[:, None, :]
    rr = np.hypot(d[..., 0], d[..., 1]) * 0.0052
    with np.errstate(divide="ignore", invalid="ignore"):
        psi = np.arctan2(d[..., 1], d[..., 0]) - np.log(rr / des.a_mm) / des.b
    ww = np.where(rr > rmin, w[None, :], 0.0)
    arg = 15.0 * np.nan_to_num(psi)
    z = (np.sum(ww * np.cos(arg), axis=1) + 1j * np.sum(ww * np.sin(arg), axis=1)) / np.maximum(ww.sum(axis=1), 1e-12)
    np.testing.assert_allclose(zr + 1j * zi, z, rtol=0, atol=1e-11)
    np.testing.assert_allclose(mag, np.abs(z), rtol=0, atol=1e-11)


def test_grid_best_below_is_grid_best_under_the_bound(default_pattern):
    rng = np.random.default_rng(21)
    width = default_pattern.design.line_width_px * default_pattern.screen.pitch_mm
    cx, cy = default_pattern.design.centre_mm
    prm = kernels.model_params(default_pattern, width)
    for _ in range(10):
        cand = np.array([cx - 9.0, cy + 7.0]) + rng.normal(0.0, 0.3, (60, 2))
        dlt = rng.normal(0.0, 2.0, (80, 2))
        full = kernels.grid_costs(cand, dlt, 0.25 * width, *prm)
        if _ % 3 == 0:
            cand[17] = cand[int(np.argmin(full))]  # an exact tie with the best: the first index wins
            full = kernels.grid_costs(cand, dlt, 0.25 * width, *prm)
        j0, c0 = kernels.grid_best(cand, dlt, 0.25 * width, int(rng.integers(0, 60)), *prm)
        assert (j0, c0) == (int(np.argmin(full)), full[int(np.argmin(full))])
        for order in (np.arange(60), rng.permutation(60), np.arange(60)[::-1].copy()):
            # a bound above the least cost: the same answer in any order
            j, c = kernels.grid_best_below(cand, dlt, 0.25 * width, order, float(full.min()) * 1.5 + 1e-9, *prm)
            assert (j, c) == (j0, c0)
            # a bound at or below it: nothing found
            j, c = kernels.grid_best_below(cand, dlt, 0.25 * width, order, float(full.min()), *prm)
            assert j == -1 and c == float(full.min())


def _ray_centre_numpy(uv, normal, weight, b, iterations=4):
    # the NumPy steps kernels.ray_irls replaced (reference)
    import math

    ang = math.atan(b) + math.pi / 2.0
    c, s = math.cos(ang), math.sin(ang)
    m = np.stack([c * normal[:, 0] - s * normal[:, 1], s * normal[:, 0] + c * normal[:, 1]], axis=1)
    rhs = np.einsum("ij,ij->i", m, uv)
    w = weight.astype(float).copy()
    for _ in range(iterations):
        a = (m * w[:, None]).T @ m
        cen = np.linalg.solve(a + 1e-9 * np.trace(a) * np.eye(2), (m * w[:, None]).T @ rhs)
        res = m @ cen - rhs
        w = weight / (1.0 + (res / (2.0 * (1.4826 * np.median(np.abs(res)) + 1e-6))) ** 2)
    res = m @ cen - rhs
    var = float(np.sum(w * res**2) / max(np.sum(w), 1e-12))
    cov = np.linalg.pinv((m * w[:, None]).T @ m) * var * max(np.sum(w), 1.0) / max(len(w) / 8.0, 1.0)
    return cen, cov


def test_ray_centre_matches_numpy_reference():
    from spiralpos.locator.spiral_fit import ray_centre_px

    rng = np.random.default_rng(22)
    b = 0.2
    for _trial in range(6):
        n = int(rng.integers(30, 4000))
        uv = rng.uniform(0.0, 1280.0, (n, 2))
        # normals whose rays (m . u = m . centre, m the normal turned by atan b + 90 deg)
        # pass through one point, a tenth of them random (outliers)
        centre = rng.uniform(-3000.0, 4000.0, 2)
        d = centre - uv
        d /= np.hypot(d[:, 0], d[:, 1])[:, None]
        ang = -np.arctan(b)
        nr = np.stack([np.cos(ang) * d[:, 0] - np.sin(ang) * d[:, 1], np.sin(ang) * d[:, 0] + np.cos(ang) * d[:, 1]], 1)
        nr += rng.normal(0.0, 0.01, nr.shape)
        nr[: n // 10] = rng.normal(size=(n // 10, 2))
        nr /= np.hypot(nr[:, 0], nr[:, 1])[:, None]
        wt = rng.uniform(1.0, 10.0, n).astype(np.float32)
        cen, cov = ray_centre_px(uv, nr, wt, b)
        cen0, cov0 = _ray_centre_numpy(uv, nr, wt, b)
        np.testing.assert_allclose(cen, cen0, rtol=0, atol=1e-8)
        np.testing.assert_allclose(cov, cov0, rtol=1e-9, atol=1e-12 * np.abs(cov0).max())
        # and the rays meet where they were made to (the inliers decide), to a small angle
        # seen from the points (far away the distance along the ray is poorly determined)
        ray = centre - uv.mean(axis=0)
        dist = float(np.hypot(*ray))
        tangential = float(ray[0] * (cen - centre)[1] - ray[1] * (cen - centre)[0]) / dist
        assert abs(tangential) < 0.01 * dist


def test_front_end_opening_shortcut_is_the_opening():
    import cv2

    from spiralpos.locator.frontend import _open_or_empty

    rng = np.random.default_rng(23)
    for trial in range(120):
        k = int(rng.choice([3, 5, 9, 13, 17, 21])) | 1
        ker = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k))
        m = np.zeros((120, 150), np.uint8)
        for _ in range(int(rng.integers(0, 6))):  # lines of various widths
            p0, p1 = rng.integers(-20, 170, 2), rng.integers(-20, 170, 2)
            cv2.line(m, (int(p0[0]), int(p0[1])), (int(p1[0]), int(p1[1])), 1, int(rng.integers(1, 2 * k)))
        if trial % 3 == 0:  # a blob (the marker) or the dark bezel along a side
            cv2.circle(m, (int(rng.integers(0, 150)), int(rng.integers(0, 120))), int(rng.integers(2, 3 * k)), 1, -1)
        if trial % 5 == 0:
            m[:, : int(rng.integers(1, 2 * k))] = 1
        if trial % 7 == 0:  # noise specks and touching lines at the image's edges
            m |= (rng.random(m.shape) < 0.2).astype(np.uint8)
        np.testing.assert_array_equal(_open_or_empty(m, ker), cv2.morphologyEx(m, cv2.MORPH_OPEN, ker))


def test_block_mean_is_opencvs_area_decimation_bit_for_bit():
    import cv2

    rng = np.random.default_rng(2026)
    for dtype in (np.uint8, np.uint16):
        img = rng.integers(0, np.iinfo(dtype).max + 1, (203, 317)).astype(dtype)
        img[:9, :9] = np.iinfo(dtype).max  # full-scale blocks: the largest sums
        for d in range(1, 9):
            hh, ww = (img.shape[0] // d) * d, (img.shape[1] // d) * d
            ref = cv2.resize(img.astype(np.float32)[:hh, :ww], (ww // d, hh // d), interpolation=cv2.INTER_AREA)
            got = kernels.block_mean(img, d)
            assert got.dtype == np.float32 and got.shape == ref.shape
            np.testing.assert_array_equal(got, ref)


def test_front_end_and_lattice_read_the_integer_plane_as_its_float_copy(twin, rng):
    from spiralpos.locator.frontend import edge_points, extract_plane, select_plane
    from spiralpos.locator.lattice.square import measure_lattice
    from spiralpos.pose import Pose

    pose = Pose(31.7, 18.4, 0.9, 0.0051)
    frame = twin.render(pose, rng).image
    raw, flt = select_plane(frame), extract_plane(frame)
    assert raw.dtype == np.uint8 and flt.dtype == np.float32
    period = twin.pattern.screen.pitch_mm / pose.scale_mm_per_px
    lw = twin.pattern.design.line_width_px * period
    a = edge_points(raw, decimation=4, period_px=period, line_width_px=lw)
    b = edge_points(flt, decimation=4, period_px=period, line_width_px=lw)
    np.testing.assert_array_equal(a.uv_px, b.uv_px)
    np.testing.assert_array_equal(a.lit_weight, b.lit_weight)
    start = (2 * np.pi / period, float(-pose.theta_rad))
    la = measure_lattice(raw, period_range_px=(10, 25), start=start, weight_small=(a.lit_weight, 4))
    lb = measure_lattice(flt, period_range_px=(10, 25), start=start, weight_small=(b.lit_weight, 4))
    assert la.success and lb.success
    assert la.kappa_rad_per_px == lb.kappa_rad_per_px and la.phi_rad == lb.phi_rad
    np.testing.assert_array_equal(la.phase_rad, lb.phase_rad)
    np.testing.assert_array_equal(la.phase_var, lb.phase_var)


@pytest.mark.parametrize("stride", [2, 3])
def test_crossings_on_every_nth_line_are_those_of_every_line(twin, rng, stride):
    """Tracking's front end scans every n-th decimated row and column: exactly the
    crossings of the full scan that lie on those lines, in the same order."""
    from spiralpos.locator.frontend import lowpass_decimated
    from spiralpos.pose import Pose

    frame = twin.render(Pose(47.3, 22.8, -2.3, 0.0061), rng).image
    lp = lowpass_decimated(frame, decimation=3, period_px=12.8)
    thr = np.float32(0.5 * (float(lp.min()) + float(lp.max())))
    wide = (rng.random(lp.shape) < 0.1).astype(np.uint8)
    ok = (rng.random(lp.shape) < 0.95).astype(np.uint8)
    full = kernels.crossings(lp, thr, ok, True, wide, 3)
    some = kernels.crossings(lp, thr, ok, True, wide, 3, stride)
    # the decimated line a crossing lies on: its row for row crossings (v integral), its
    # column for column crossings
    r = full[0][:, 1] / 3 - 0.5
    c = full[0][:, 0] / 3 - 0.5
    along_row = np.isclose(r, np.round(r), atol=1e-9, rtol=0)
    keep = np.where(along_row, np.round(r) % stride == 0, np.round(c) % stride == 0)
    assert 0 < keep.sum() < 0.7 * keep.size
    for a, b in zip(some, full):
        np.testing.assert_array_equal(a, b[keep])


def test_front_end_with_known_wide_ink_skips_only_the_wide_search(twin, rng):
    from spiralpos.locator.frontend import edge_points
    from spiralpos.pose import Pose

    frame = twin.render(Pose(44.6, 25.1, 0.4, 0.0062), rng).image  # the marker in view
    kw = dict(decimation=3, period_px=12.6, line_width_px=25.2)
    full = edge_points(frame, **kw)
    assert full.marker_blob and full.wide.any()
    for hint in (True, False):
        quick = edge_points(frame, **kw, wide_ink=hint)
        assert quick.marker_blob is hint and not quick.wide.any()
        np.testing.assert_array_equal(quick.uv_px, full.uv_px)
        np.testing.assert_array_equal(quick.lit_weight, full.lit_weight)


def test_lattice_search_reads_the_integer_plane_as_its_float_copy(twin, rng):
    from spiralpos.locator.frontend import extract_plane, select_plane
    from spiralpos.locator.lattice.square import coarse_lattice
    from spiralpos.pose import Pose

    frame = twin.render(Pose(20.3, 33.1, 2.2, 0.0066), rng).image
    a = coarse_lattice(select_plane(frame), period_range_px=(9, 16))
    b = coarse_lattice(extract_plane(frame), period_range_px=(9, 16))
    assert a is not None and a == b


def test_atan2_polynomial_is_atan2_to_rounding():
    from numba import njit

    from spiralpos.locator.kernels.spiral import _atan2

    @njit
    def many(y, x):
        out = np.empty(y.shape[0])
        for i in range(y.shape[0]):
            out[i] = _atan2(y[i], x[i])
        return out

    rng = np.random.default_rng(5)
    for scale in (1e-9, 1.0, 1e4):
        x, y = rng.normal(size=(2, 200_000)) * scale
        np.testing.assert_allclose(many(y, x), np.arctan2(y, x), rtol=0, atol=2e-15)
    # the axes, the diagonals and the reduction's switch point tan(pi / 8)
    t8 = np.tan(np.pi / 8)
    x = np.array([1.0, -1.0, 0.0, 0.0, 1.0, -1.0, 1.0, -1.0, 1.0, 1.0, -1.0, t8, -t8])
    y = np.array([0.0, 0.0, 1.0, -1.0, 1.0, 1.0, -1.0, -1.0, t8, -t8, t8, 1.0, -1.0])
    np.testing.assert_allclose(many(y, x), np.arctan2(y, x), rtol=0, atol=2e-15)


def test_label_areas_are_opencvs_component_areas(rng):
    import cv2

    for density in (0.05, 0.3, 0.6):
        mask = (rng.random((97, 131)) < density).astype(np.uint8)
        n, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
        n2, labels2 = cv2.connectedComponents(mask, connectivity=8)
        assert n2 == n and np.array_equal(labels2, labels)
        np.testing.assert_array_equal(kernels.label_areas(labels2, n2), stats[:, cv2.CC_STAT_AREA])
