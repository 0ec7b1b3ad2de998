"""Peers: the fiducial patterns a user would show instead of the spiral, and their pipelines.

Not part of the core (the core never imports it): it exists to measure spiralpos against
AprilTags and ChArUco on the same screen, camera and twin (benchmarks/peers.py).

    from spiralpos.peers import peer_preset, AprilTagLocator, CharucoLocator
    tags = peer_preset("apriltag")              # renders with spiralpos.twin.Twin
    fix = AprilTagLocator(tags).locate(frame)   # PeerFix(status, x_mm, y_mm, theta_rad, ...)
"""

from .apriltag import APRILTAG_DEFAULTS, AprilTagLocator
from .charuco import CHARUCO_DEFAULTS, CharucoLocator
from .common import PeerFix
from .fit import PoseFit, fit_pose
from .patterns import CharucoDesign, PeerPattern, TagGridDesign, load_peer_pattern, peer_preset

__all__ = [
    "AprilTagLocator",
    "CharucoLocator",
    "PeerFix",
    "PoseFit",
    "fit_pose",
    "PeerPattern",
    "TagGridDesign",
    "CharucoDesign",
    "peer_preset",
    "load_peer_pattern",
    "APRILTAG_DEFAULTS",
    "CHARUCO_DEFAULTS",
]
