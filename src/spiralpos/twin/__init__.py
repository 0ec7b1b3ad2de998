"""Digital twin of the rig: physically modelled camera frames of the screen, with truth.

    from spiralpos.twin import Twin, ScreenModel, CameraModel, SensorModel
    twin = Twin(pattern, screen=ScreenModel(), camera=CameraModel(), sensor=SensorModel())
    r = twin.render(pose, rng)      # r.image, r.raw, r.clean, r.pose, r.to_dict()
    b = crlb(twin, pose)            # Cramer-Rao bound of the pose

See docs/twin.md for the model, its parameters and the derivation of the bound.
"""

from .crlb import CRLBResult, crlb
from .optics import CameraModel
from .poses import sweep_poses
from .render import FRAME_FORMAT, Rendered, Twin, load_frame_json
from .screen import ScreenModel
from .sensor import SensorModel

__all__ = [
    "Twin",
    "ScreenModel",
    "CameraModel",
    "SensorModel",
    "Rendered",
    "crlb",
    "CRLBResult",
    "load_frame_json",
    "FRAME_FORMAT",
    "sweep_poses",
]
