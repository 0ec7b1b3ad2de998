"""Helpers for the twin's tests: small synthetic screens whose images are known."""

from __future__ import annotations

import numpy as np

from spiralpos.pattern import Screen


class ArrayPattern:
    """A pattern given directly by its framebuffer (what the twin needs of a Pattern)."""

    def __init__(self, framebuffer: np.ndarray, pitch_mm: float = 25.4 / 326.0, gamma: float = 2.2):
        fb = np.asarray(framebuffer, dtype=np.uint8)
        self.screen = Screen(width_px=fb.shape[1], height_px=fb.shape[0], pitch_mm=pitch_mm, gamma=gamma)
        self.framebuffer = fb

    def to_dict(self) -> dict:
        return {
            "screen": {
                "width_px": self.screen.width_px,
                "height_px": self.screen.height_px,
                "pitch_mm": self.screen.pitch_mm,
                "gamma": self.screen.gamma,
            }
        }
