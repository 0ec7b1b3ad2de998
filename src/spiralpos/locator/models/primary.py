"""The lattice reference a single-primary pattern gives: its light's centroid by the layout.

A white pattern's lattice marks the centroid of each LCD pixel's light *as this camera
sees it*: with RGB stripes a mono sensor weighs the three stripes unequally, which moves
that centroid by micrometres (a per-camera constant, calibrated into camera.json's
``lattice``, else p/8 of uncertainty).  A pattern that drives one primary alone
(``spiralpos pattern --primary green``) lights one sub-pixel per pixel: its light's
centroid is that sub-pixel's centre by the panel's layout
(:meth:`spiralpos.pattern.Screen.subpixel_centre`), whatever the sensor's colour
response, so every harmonic's offset is known without a calibration.

What is left is the light the dark sub-pixels still leak (the black level, 1/1000 of
white on a 1000:1 panel), seen with the sensor's weights of the other primaries: on
three stripes it moves the x fundamental by some d (14 nm for a sensor weighing R, G, B
1 / 0.6 / 0.2 at 1/1000) and the 2nd harmonic by -d / 2, the 3rd not at all
(:func:`leak_shifts`).  The fusion fits d with the position
(:func:`spiralpos.locator.fusion.fuse`'s ``leak``), so the fix is free of it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import replace

from ...pattern import Pattern
from .camera import LatticeOffsets

__all__ = [
    "primary_lattice",
    "with_signs",
    "leak_shifts",
    "coarse_shifted",
    "LEAK_PRIOR_MM",
    "LAYOUT_SIGMA_MM",
    "PRIMARY_FLOOR_MM",
]

# The sub-pixel's place in its pixel is a photomask's: taken as good to 0.5 nm (the offsets'
# sigma, in every fix's covariance).
LAYOUT_SIGMA_MM = 0.5e-6
# Each harmonic's systematic floor (camera.json's ``lattice.scatter_mm`` for a white
# pattern, measured there by the calibration): on uncalibrated green twin frames of four
# sensors each harmonic's scatter beyond its noise was at most 1-1.5 nm (y's 1st and 2nd;
# x's 0-0.7 nm).  The default floor for uncalibrated white fixes, 1 nm times the squared
# amplitude ratio to the strongest harmonic, would put x's 2nd at 7 nm.
PRIMARY_FLOOR_MM = 1.5e-6
# The prior sigma of the dark sub-pixels' shift d of the stripe axis's fundamental (mm):
# b |w1 - w2| sin(2 pi / 3) / w times p / (2 pi), 14 nm for b = 1e-3 and weights
# 1 / 0.6 / 0.2; 20 nm covers a 1000:1 panel for |w1 - w2| up to 1.9 w.  The frame's 1st
# and 2nd harmonics measure d to ~1 nm, so the prior hardly matters where both are seen.
LEAK_PRIOR_MM = 20e-6


def primary_lattice(pattern: Pattern) -> LatticeOffsets | None:
    """camera.json's ``lattice`` record for a single-primary pattern, from the layout alone:
    every harmonic's offset the primary's sub-pixel centre, its sigma :data:`LAYOUT_SIGMA_MM`,
    each harmonic's floor :data:`PRIMARY_FLOOR_MM`, no calibrated depths; None for a white
    pattern (the camera's calibration, or none, applies).

    Parameters
    ----------
    pattern : Pattern
        The pattern on the screen (its ``primary`` and ``screen.subpixel_layout``).

    Returns
    -------
    LatticeOffsets or None
        The offsets, mm, screen frame; None for white.
    """
    centre = pattern.screen.subpixel_centre(pattern.primary)
    if centre is None:
        return None
    p = pattern.screen.pitch_mm
    cx, cy = float(centre[0] * p), float(centre[1] * p)
    floor = (PRIMARY_FLOOR_MM,) * 3
    return LatticeOffsets(
        offset_mm=(cx, cy),
        offset_sigma_mm=(LAYOUT_SIGMA_MM, LAYOUT_SIGMA_MM),
        harmonic_offsets_mm=((cx, cx), (cy, cy)),
        scatter_mm=(floor, floor),
    )


def leak_shifts(pattern: Pattern, harmonics: Sequence[int]) -> tuple:
    """Per axis the dark sub-pixels' shift of each harmonic per unit shift of the
    fundamental, with its prior sigma (``fuse``'s ``leak``), or None per axis.

    Three stripes a third of a pitch apart, the shown one with weight w and the dark ones
    with w1, w2 at the black level b, make harmonic m's phasor w + b (w1 e^{i 2 pi m / 3} +
    w2 e^{-i 2 pi m / 3}): its phase moves by b (w1 - w2) sin(2 pi m / 3) / w, its
    position by that over m k, so c_m = sin(2 pi m / 3) / (m sin(2 pi / 3)): 1, -1/2, 0.
    Along the stripes (y) every sub-pixel is at the same place: no shift.

    Parameters
    ----------
    pattern : Pattern
        A single-primary pattern.
    harmonics : sequence of int
        The lattice's harmonic orders.

    Returns
    -------
    (tuple or None, tuple or None)
        For x ((c_m per harmonic), LEAK_PRIOR_MM) on a stripe layout; None for y, and for
        both axes of a white pattern.
    """
    if not pattern.single_primary:
        return (None, None)
    s1 = math.sin(2 * math.pi / 3)
    shifts = tuple(math.sin(2 * math.pi * m / 3) / (m * s1) for m in harmonics)
    return ((shifts, LEAK_PRIOR_MM), None)


def with_signs(offsets: LatticeOffsets, phases: Sequence, harmonics: Sequence[int], pitch_mm: float) -> LatticeOffsets:
    """The offsets with each higher harmonic's sign read from the frame.

    A sub-pixel's opening is a box: harmonic m of its light has the amplitude of
    sinc(pi m f), f the open fraction, whose sign the layout does not say (the y opening's
    2nd harmonic is negative for f > 1/2, its 3rd for 1/3 < f < 2/3): a negative one
    puts the harmonic's crests half its period, p / (2 m), from the sub-pixel's centre.
    The fundamental (always positive) tells them apart: each harmonic's position modulo
    p / m is compared with the fundamental's, and where they are more than p / (4 m)
    apart the harmonic's offset moves by p / (2 m).  The fundamental is good to nm, the
    decision's margin is p / (4 m) (6.5 um for the 3rd): a view whose fundamental is too
    poor for it gives harmonics that disagree, which the fusion's Birge check refuses.

    Parameters
    ----------
    offsets : LatticeOffsets
        :func:`primary_lattice`'s.
    phases : (ndarray, ndarray)
        The x and y axes' harmonic phases, rad (:func:`~spiralpos.locator.fusion.axis_phases`).
    harmonics : sequence of int
        The harmonic orders of ``phases`` (1 first).
    pitch_mm : float
        The screen's pixel pitch, mm.

    Returns
    -------
    LatticeOffsets
        With ``harmonic_offsets_mm`` shifted where a harmonic's sign is negative.
    """
    p = pitch_mm
    table = []
    for axis in range(2):
        ph = phases[axis]
        x1 = p * (ph[0] / (2 * math.pi) + 0.5) + offsets.offset_mm[axis]
        row = []
        for j, m in enumerate(harmonics[1:], start=1):
            off = offsets.harmonic_offsets_mm[axis][j - 1]
            if math.isfinite(ph[j]) and math.isfinite(ph[0]):
                per = p / m
                xm = p * (ph[j] / (2 * math.pi) + m / 2.0) / m + off
                d = (x1 - xm) - per * round((x1 - xm) / per)
                if abs(d) > per / 4.0:
                    off += per / 2.0
            row.append(off)
        table.append(tuple(row))
    (x2, x3), (y2, y3) = table[0], table[1]
    return replace(offsets, harmonic_offsets_mm=((x2, x3), (y2, y3)))


def coarse_shifted(pattern: Pattern, xy_mm: Sequence[float]) -> tuple[float, float]:
    """A spiral fit's position corrected for where a single-primary pattern's light is.

    The spiral model draws the framebuffer at the pixel centres; a single primary shows
    it at its sub-pixel's centre s (a red stripe's: -p / 3), so the fit of a frame taken
    at x finds x - s.  Returns the fit's position plus s (unchanged for white), mm.

    Parameters
    ----------
    pattern : Pattern
        The pattern on the screen.
    xy_mm : (float, float)
        The spiral fit's position, mm.

    Returns
    -------
    (float, float)
        The position, mm.
    """
    centre = pattern.screen.subpixel_centre(pattern.primary)
    if centre is None:
        return (float(xy_mm[0]), float(xy_mm[1]))
    p = pattern.screen.pitch_mm
    return (float(xy_mm[0] + centre[0] * p), float(xy_mm[1] + centre[1] * p))
