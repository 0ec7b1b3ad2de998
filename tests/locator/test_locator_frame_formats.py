"""The same view as 8-bit mono, BGR (green plane) and 16-bit mono gives the same fix."""

from __future__ import annotations

import numpy as np

from spiralpos.locator import locate
from spiralpos.pose import Pose


def test_bgr_and_16_bit_frames_locate_as_the_mono_frame(twin, default_pattern, calibrated_camera, rng):
    pose = Pose(27.4, 31.3, -0.6, 0.00523)
    mono = twin.render(pose, rng).image
    ref = locate(mono, default_pattern, calibrated_camera)
    assert ref.ok, ref.reason
    # BGR with the view in green and unrelated blue / red planes: bit for bit the mono fix
    bgr = np.stack([np.full_like(mono, 17), mono, rng.integers(0, 256, mono.shape, dtype=np.uint8)], axis=2)
    fb = locate(bgr, default_pattern, calibrated_camera)
    assert fb.ok, fb.reason
    assert (fb.x_mm, fb.y_mm, fb.theta_rad, fb.scale_mm_per_px) == (
        ref.x_mm,
        ref.y_mm,
        ref.theta_rad,
        ref.scale_mm_per_px,
    )
    # 16-bit (the 8-bit values times 256): the lattice phase does not depend on the gain
    f16 = locate(mono.astype(np.uint16) * 256, default_pattern, calibrated_camera)
    assert f16.ok, f16.reason
    assert abs(f16.x_mm - ref.x_mm) < 0.05e-6 and abs(f16.y_mm - ref.y_mm) < 0.05e-6
    assert abs(f16.scale_mm_per_px / ref.scale_mm_per_px - 1) < 1e-9
    # and it is the true pose, to the nanometre level
    assert abs(ref.x_mm - pose.x_mm) < 5 * ref.sigma_x_mm and abs(ref.y_mm - pose.y_mm) < 5 * ref.sigma_y_mm
