"""How an LCD turns its framebuffer into light: gamma, sub-pixel apertures, backlight.

The emitted radiance of the panel is modelled as a sum of boxes, one per sub-pixel
opening: LCD pixel (row i, column j) emits ``L[i, j]`` (linear light, 0 .. 1) through
each of its openings, and nothing through the black matrix between them or beyond the
screen's edge (dark bezel).  Every opening is an axis-aligned rectangle in screen
coordinates, separable into an x interval and a y interval inside the pixel cell; that
separability is what makes the blurred emission cheap and exact (see ``render.py``).

Two layouts:

* ``"rgb-stripe"``: three vertical stripes R, G, B from left to right, each ``p / 3`` wide,
  of which the fraction ``fill_x`` is open (centred in its third), and the fraction
  ``fill_y`` of the pixel's height open (centred);
* ``"square"``: one centred opening, ``fill_x * p`` wide and ``fill_y * p`` high, that
  emits all three primaries (the simple case; with ``fill_x = fill_y = 1`` the screen is
  uniformly lit).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from ..errors import ConfigError

__all__ = ["ScreenModel", "LAYOUTS"]

LAYOUTS = ("rgb-stripe", "square")
STRIPE_ORDERS = ("RGB", "BGR")


def _check_fraction(name: str, value, *, allow_zero: bool = False) -> None:
    ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
    if ok:
        ok = (0.0 <= value <= 1.0) if allow_zero else (0.0 < value <= 1.0)
    if not ok:
        raise ConfigError(f"screen_model.{name}", value, "a number in [0, 1]" if allow_zero else "a number in (0, 1]")


@dataclass(frozen=True)
class ScreenModel:
    """Emission model of the LCD panel.

    Parameters
    ----------
    layout : str
        ``"rgb-stripe"`` (default) or ``"square"``; see the module docstring.
    fill_x : float
        Open fraction of each stripe's width (rgb-stripe) or of the pixel width (square),
        in (0, 1].  The rest is black matrix.
    fill_y : float
        Open fraction of the pixel height, in (0, 1].
    gamma : float or None
        Display gamma: linear light = (framebuffer / 255) ** gamma.  None takes the
        pattern's ``screen.gamma`` (the gamma the framebuffer was encoded for).
    black_level : float
        Light a black pixel still leaks, as a fraction of white (1 / contrast ratio), in
        [0, 1).  The bezel beyond the screen's edge emits nothing.
    backlight_falloff : float
        Backlight non-uniformity: relative loss at the screen's corners of a quadratic
        fall-off from the centre, in [0, 1).
    backlight_gradient_x, backlight_gradient_y : float
        Linear backlight gradient: relative change from the centre to the right (bottom)
        edge, in (-1, 1).
    stripe_order : str
        Primaries of the stripes from left to right: ``"RGB"`` (default) or ``"BGR"``.
    pixel_scatter : float
        Pixel-to-pixel luminance non-uniformity: relative RMS of a fixed random factor
        per LCD pixel, in [0, 0.5).  Fixed by ``scatter_seed`` (a property of the panel).
    scatter_seed : int
        Seed of that pattern of factors (>= 0).
    ambient : float
        Stray light reflected by the screen and bezel into every camera pixel, as a
        fraction of a fully open white emitter (L = 1), in [0, 1).
    """

    layout: str = "rgb-stripe"
    fill_x: float = 0.75
    fill_y: float = 0.80
    gamma: float | None = None
    black_level: float = 0.001
    backlight_falloff: float = 0.0
    backlight_gradient_x: float = 0.0
    backlight_gradient_y: float = 0.0
    stripe_order: str = "RGB"
    pixel_scatter: float = 0.0
    scatter_seed: int = 0
    ambient: float = 0.0

    def __post_init__(self):
        if self.layout not in LAYOUTS:
            raise ConfigError("screen_model.layout", self.layout, f"one of {', '.join(LAYOUTS)}")
        _check_fraction("fill_x", self.fill_x)
        _check_fraction("fill_y", self.fill_y)
        if self.gamma is not None and not (
            isinstance(self.gamma, (int, float)) and math.isfinite(self.gamma) and 0.1 <= self.gamma <= 10
        ):
            raise ConfigError("screen_model.gamma", self.gamma, "None or a number in 0.1 .. 10")
        _check_fraction("black_level", self.black_level, allow_zero=True)
        if self.black_level >= 1:
            raise ConfigError("screen_model.black_level", self.black_level, "a number in [0, 1)")
        _check_fraction("backlight_falloff", self.backlight_falloff, allow_zero=True)
        if self.backlight_falloff >= 1:
            raise ConfigError("screen_model.backlight_falloff", self.backlight_falloff, "a number in [0, 1)")
        for f in ("backlight_gradient_x", "backlight_gradient_y"):
            v = getattr(self, f)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and -1 < v < 1):
                raise ConfigError(f"screen_model.{f}", v, "a number in (-1, 1)")
        if self.stripe_order not in STRIPE_ORDERS:
            raise ConfigError("screen_model.stripe_order", self.stripe_order, f"one of {', '.join(STRIPE_ORDERS)}")
        v = self.pixel_scatter
        if not (isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and 0 <= v < 0.5):
            raise ConfigError("screen_model.pixel_scatter", v, "a number in [0, 0.5)")
        v = self.scatter_seed
        if not isinstance(v, (int, np.integer)) or isinstance(v, bool) or v < 0:
            raise ConfigError("screen_model.scatter_seed", v, "an integer >= 0")
        v = self.ambient
        if not (isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and 0 <= v < 1):
            raise ConfigError("screen_model.ambient", v, "a number in [0, 1)")

    # -- geometry of the openings, in units of the pitch, relative to the pixel cell ------
    def x_openings(self) -> list[tuple[float, float, int | None]]:
        """Openings along x: (lo, hi, primary) in pitch units within [0, 1].

        ``primary`` is 0, 1, 2 for R, G, B, or None for an opening that emits all three.
        """
        if self.layout == "square":
            h = self.fill_x / 2.0
            return [(0.5 - h, 0.5 + h, None)]
        third = 1.0 / 3.0
        h = self.fill_x * third / 2.0
        order = (0, 1, 2) if self.stripe_order == "RGB" else (2, 1, 0)
        return [((k + 0.5) * third - h, (k + 0.5) * third + h, order[k]) for k in range(3)]

    def y_opening(self) -> tuple[float, float]:
        """The opening along y: (lo, hi) in pitch units within [0, 1]."""
        h = self.fill_y / 2.0
        return (0.5 - h, 0.5 + h)

    @staticmethod
    def opening_weight(primary: int | None, weights) -> float:
        """What a sensor channel with primary ``weights`` sees of one opening per unit L.

        A stripe emits its primary at radiance 1; a square opening emits white as the mean
        of the three primaries, so that a fully open square panel and a fully open stripe
        panel have the same mean brightness.
        """
        w = np.asarray(weights, float)
        return float(w.mean() if primary is None else w[primary])

    @staticmethod
    def opening_weights(primary: int | None, weights, shown: int | None) -> tuple[float, float]:
        """(driven, dark): what a channel with primary ``weights`` sees of one opening per
        unit L, from the primaries the framebuffer drives and from those it holds dark.

        ``shown``: the one primary (0 R, 1 G, 2 B) a single-primary pattern drives, None
        for white (all three: then nothing is held dark).  A dark sub-pixel still emits the
        black level (its own framebuffer value is 0).
        """
        w = np.asarray(weights, float)
        if shown is None:
            return ScreenModel.opening_weight(primary, w), 0.0
        if primary is None:  # a square opening: white as the mean of the three primaries
            return float(w[shown] / 3.0), float((w.sum() - w[shown]) / 3.0)
        return (float(w[primary]), 0.0) if primary == shown else (0.0, float(w[primary]))

    def emission_centroid(self, weights, shown: int | None = None) -> tuple[float, float]:
        """Centroid of one lit pixel's emission seen with primary ``weights``, relative to
        the pixel centre, in pitch units (x, y).  Unequal weights of the stripes move it off
        the centre in x: a per-camera constant of the lattice phase.  ``shown``: the one
        primary a single-primary pattern drives (its dark sub-pixels at the black level),
        None for white."""
        w = np.asarray(weights, float)
        num = den = 0.0
        for lo, hi, c in self.x_openings():
            if shown is None:
                a = (hi - lo) * self.opening_weight(c, w)
            else:
                driven, dark = self.opening_weights(c, w, shown)
                a = (hi - lo) * (driven + self.black_level * dark)
            num += a * (lo + hi) / 2.0
            den += a
        lo_y, hi_y = self.y_opening()
        return (num / den - 0.5, (lo_y + hi_y) / 2.0 - 0.5)

    def mean_emission(self, weights) -> float:
        """Mean emission of a fully white area (per unit L) seen with primary ``weights``."""
        w = np.asarray(weights, float)
        tot = sum((hi - lo) * self.opening_weight(c, w) for lo, hi, c in self.x_openings())
        lo_y, hi_y = self.y_opening()
        return float(tot * (hi_y - lo_y))

    # -- light per LCD pixel --------------------------------------------------------------
    def effective_gamma(self, pattern) -> float:
        return float(pattern.screen.gamma if self.gamma is None else self.gamma)

    def linear_light(self, pattern, *, dark: bool = False) -> np.ndarray:
        """Linear light L[i, j] (float64, rows x cols) each LCD pixel emits, backlight included.

        ``dark``: instead, what its sub-pixels held at 0 emit (the black level), the
        primaries a single-primary pattern does not drive.
        """
        fb = np.asarray(pattern.framebuffer)
        scr = pattern.screen
        if fb.dtype != np.uint8 or fb.shape != (scr.height_px, scr.width_px):
            raise ConfigError(
                "pattern.framebuffer",
                f"{fb.shape} {fb.dtype}",
                f"a ({scr.height_px}, {scr.width_px}) uint8 array (rows x cols of the screen)",
            )
        if dark:
            light = np.full(fb.shape, float(self.black_level))
        else:
            g = self.effective_gamma(pattern)
            lut = self.black_level + (1.0 - self.black_level) * (np.arange(256) / 255.0) ** g
            light = lut[fb]
        if self.backlight_falloff or self.backlight_gradient_x or self.backlight_gradient_y:
            rows, cols = fb.shape
            # normalised coordinates: -1 at the left/top edge, +1 at the right/bottom edge
            xn = (np.arange(cols) + 0.5) / cols * 2.0 - 1.0
            yn = (np.arange(rows) + 0.5) / rows * 2.0 - 1.0
            field = (
                1.0
                - self.backlight_falloff * (yn[:, None] ** 2 + xn[None, :] ** 2) / 2.0
                + self.backlight_gradient_x * xn[None, :]
                + self.backlight_gradient_y * yn[:, None]
            )
            light = light * np.clip(field, 0.0, None)
        if self.pixel_scatter:
            # a fixed property of the panel, not frame noise: its own seeded generator
            rng = np.random.default_rng(self.scatter_seed)
            light = light * np.clip(1.0 + self.pixel_scatter * rng.standard_normal(light.shape), 0.0, None)
        return light

    def to_dict(self) -> dict:
        return asdict(self)
