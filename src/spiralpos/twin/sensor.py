"""The image sensor after the EMVA 1288 linear camera model.

Per pixel, with mu_p photons expected during the exposure:

* electrons: n_e ~ Poisson(eta mu_p + mu_dark) (shot noise, quantum efficiency eta,
  dark electrons mu_dark), at most the full well;
* read (temporal dark) noise: + N(0, sigma_d^2) electrons;
* digital value: y = round(K n_e + mu_y_dark) DN, clipped to 0 .. 2^bits - 1 (saturation),
  with system gain K (DN per electron) and dark offset mu_y_dark.

So the mean is K (eta mu_p + mu_dark) + mu_y_dark and the variance
K^2 (eta mu_p + mu_dark + sigma_d^2) + 1/12 (quantisation) below saturation: the photon
transfer relation the tests check.

Colour sensors carry a Bayer mosaic; each sensor channel sees the three primaries of the
screen with the weights of one row of ``colour_matrix`` (crosstalk included).  A mono
sensor sees them with ``mono_weights`` (the panel's primaries are not equally bright to a
silicon sensor: that imbalance is what makes the RGB stripes visible to it).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from ..errors import ConfigError

__all__ = ["SensorModel", "COLOURS", "BAYER_CODES"]

# Bayer layouts by the colours of the top-left 2 x 2 block, read row by row.
COLOURS = ("mono", "bayer-rggb", "bayer-bggr", "bayer-grbg", "bayer-gbrg")
_BAYER_CHANNELS = {  # sensor channel (0 R, 1 G, 2 B) at (row % 2, col % 2)
    "bayer-rggb": ((0, 1), (1, 2)),
    "bayer-bggr": ((2, 1), (1, 0)),
    "bayer-grbg": ((1, 0), (2, 1)),
    "bayer-gbrg": ((1, 2), (0, 1)),
}
# OpenCV names a Bayer pattern by the second row's second and third pixels.
BAYER_CODES = {
    "bayer-rggb": "COLOR_BayerBG2BGR",
    "bayer-bggr": "COLOR_BayerRG2BGR",
    "bayer-grbg": "COLOR_BayerGB2BGR",
    "bayer-gbrg": "COLOR_BayerGR2BGR",
}


def _positive(name, value, *, allow_zero=False, hi=math.inf):
    ok = isinstance(value, (int, float, np.floating, np.integer)) and not isinstance(value, bool)
    ok = ok and math.isfinite(value) and (value >= 0 if allow_zero else value > 0) and value <= hi
    if not ok:
        raise ConfigError(
            f"sensor.{name}",
            value,
            f"a finite number {'>=' if allow_zero else '>'} 0" + ("" if hi == math.inf else f" and <= {hi}"),
        )


@dataclass(frozen=True)
class SensorModel:
    """EMVA 1288 sensor model.

    Parameters
    ----------
    colour : str
        ``"mono"`` or a Bayer layout ``"bayer-rggb"`` (default colour), ``"bayer-bggr"``,
        ``"bayer-grbg"``, ``"bayer-gbrg"``.
    bit_depth : int
        8, 10, 12 or 16 bits; 8-bit frames are uint8, deeper ones uint16 (values in the low
        bits).
    exposure_photons_per_px : float
        Photons a camera pixel collects during the exposure from a fully open, fully white
        emitter (L = 1 over the whole pixel footprint, primary weight 1).  A white screen
        area delivers less, by the open fraction of its sub-pixels.
    quantum_efficiency : float
        eta, electrons per photon, in (0, 1].
    full_well_e : float
        Saturation capacity, electrons.
    read_noise_e : float
        sigma_d, temporal dark noise, electrons RMS.
    dark_current_e : float
        mu_dark, mean dark electrons per exposure (Poisson).
    dark_offset_dn : float
        mu_y_dark, the digital value of a dark pixel, DN.
    gain_dn_per_e : float or None
        System gain K, DN per electron; None maps the full well onto the full digital range,
        K = (2^bits - 1) / full_well_e.
    mono_weights : (float, float, float)
        Response of a mono sensor to the screen's R, G, B primaries.
    colour_matrix : 3 x 3 floats
        Row k: response of sensor channel k (R, G, B) to the screen's R, G, B primaries.
    white_balance : (float, float, float)
        Digital gains of the R, G, B pixels of a Bayer sensor (as a camera's white
        balance applies them before the output is quantised); the effective system gain
        of a pixel is K times its channel's factor.  Ignored by a mono sensor.
    """

    colour: str = "mono"
    bit_depth: int = 8
    exposure_photons_per_px: float = 17500.0
    quantum_efficiency: float = 0.6
    full_well_e: float = 10000.0
    read_noise_e: float = 8.0
    dark_current_e: float = 0.0
    dark_offset_dn: float = 2.0
    gain_dn_per_e: float | None = None
    mono_weights: tuple[float, float, float] = (0.9, 1.0, 0.7)
    colour_matrix: tuple[tuple[float, float, float], ...] = ((0.85, 0.10, 0.02), (0.12, 1.00, 0.15), (0.02, 0.10, 0.75))
    white_balance: tuple[float, float, float] = (1.0, 1.0, 1.0)

    def __post_init__(self):
        if self.colour not in COLOURS:
            raise ConfigError("sensor.colour", self.colour, f"one of {', '.join(COLOURS)}")
        if self.bit_depth not in (8, 10, 12, 16) or isinstance(self.bit_depth, bool):
            raise ConfigError("sensor.bit_depth", self.bit_depth, "one of 8, 10, 12, 16")
        _positive("exposure_photons_per_px", self.exposure_photons_per_px, allow_zero=True, hi=1e9)
        _positive("quantum_efficiency", self.quantum_efficiency, hi=1.0)
        _positive("full_well_e", self.full_well_e, hi=1e8)
        _positive("read_noise_e", self.read_noise_e, allow_zero=True, hi=1e6)
        _positive("dark_current_e", self.dark_current_e, allow_zero=True, hi=1e8)
        _positive("dark_offset_dn", self.dark_offset_dn, allow_zero=True, hi=self.max_dn)
        if self.gain_dn_per_e is not None:
            _positive("gain_dn_per_e", self.gain_dn_per_e, hi=1e6)
        w = np.asarray(self.mono_weights, float) if _is_numeric_seq(self.mono_weights, 3) else None
        if w is None or not np.all(np.isfinite(w)) or np.any(w < 0) or w.sum() <= 0:
            raise ConfigError("sensor.mono_weights", self.mono_weights, "three finite numbers >= 0, not all 0")
        ok = (
            isinstance(self.colour_matrix, (tuple, list))
            and len(self.colour_matrix) == 3
            and all(_is_numeric_seq(r, 3) for r in self.colour_matrix)
        )
        m = np.asarray(self.colour_matrix, float) if ok else None
        if m is None or not np.all(np.isfinite(m)) or np.any(m < 0) or np.any(m.sum(axis=1) <= 0):
            raise ConfigError(
                "sensor.colour_matrix", self.colour_matrix, "3 rows of 3 finite numbers >= 0, no row all 0"
            )
        wb = np.asarray(self.white_balance, float) if _is_numeric_seq(self.white_balance, 3) else None
        if wb is None or not np.all(np.isfinite(wb)) or np.any(wb <= 0) or np.any(wb > 100):
            raise ConfigError("sensor.white_balance", self.white_balance, "three finite numbers in (0, 100]")

    # -- derived figures ------------------------------------------------------------------
    @property
    def max_dn(self) -> int:
        return 2**self.bit_depth - 1

    @property
    def gain(self) -> float:
        """System gain K, DN per electron."""
        return float(self.gain_dn_per_e) if self.gain_dn_per_e is not None else self.max_dn / self.full_well_e

    @property
    def dtype(self):
        return np.uint8 if self.bit_depth == 8 else np.uint16

    @property
    def is_colour(self) -> bool:
        return self.colour != "mono"

    def channel_map(self) -> tuple[tuple[int, int], tuple[int, int]]:
        """Sensor channel (0 R, 1 G, 2 B) at (row % 2, col % 2); mono: all 0 (one channel)."""
        return _BAYER_CHANNELS.get(self.colour, ((0, 0), (0, 0)))

    def primary_weights(self, channel: int) -> np.ndarray:
        """Response of sensor channel ``channel`` to the screen's R, G, B primaries."""
        if not self.is_colour:
            return np.asarray(self.mono_weights, float)
        return np.asarray(self.colour_matrix[channel], float)

    def gain_map(self, shape_hw) -> float | np.ndarray:
        """System gain per pixel of a raw frame of ``shape_hw``, DN/e- (a scalar for mono or
        for a Bayer sensor without white balance; the mosaic starts at pixel (0, 0))."""
        if not self.is_colour or tuple(self.white_balance) == (1.0, 1.0, 1.0):
            return self.gain
        h, w = shape_hw
        cmap = self.channel_map()
        wb = np.asarray(self.white_balance, float)
        tile = np.array([[wb[cmap[0][0]], wb[cmap[0][1]]], [wb[cmap[1][0]], wb[cmap[1][1]]]])
        return self.gain * np.tile(tile, ((h + 1) // 2, (w + 1) // 2))[:h, :w]

    def _gain_for(self, photons: np.ndarray):
        return self.gain_map(photons.shape) if photons.ndim == 2 else self.gain

    # -- the model ------------------------------------------------------------------------
    def mean_electrons(self, photons) -> np.ndarray:
        """Expected electrons (before the full-well limit) for expected photons."""
        return self.quantum_efficiency * np.asarray(photons, float) + self.dark_current_e

    def expected_dn(self, photons) -> np.ndarray:
        """Noise-free digital value (float64, DN): the mean of the model, saturation included.

        The mean near saturation is taken as the clipped mean (the bias of clipping a
        noisy value is below one noise sigma and only matters within a few sigma of the
        full well).
        """
        photons = np.asarray(photons, float)
        e = np.minimum(self.mean_electrons(photons), self.full_well_e)
        return np.clip(self._gain_for(photons) * e + self.dark_offset_dn, 0.0, float(self.max_dn))

    def variance_dn2(self, photons) -> np.ndarray:
        """Temporal noise variance of the digital value, DN^2 (photon transfer relation)."""
        photons = np.asarray(photons, float)
        e = np.minimum(self.mean_electrons(photons), self.full_well_e)
        return self._gain_for(photons) ** 2 * (e + self.read_noise_e**2) + 1.0 / 12.0

    def sample(self, photons, rng: np.random.Generator) -> np.ndarray:
        """One noisy digital frame (uint8 or uint16) for expected photons per pixel."""
        if not isinstance(rng, np.random.Generator):
            raise ConfigError("rng", type(rng).__name__, "a numpy.random.Generator")
        photons = np.asarray(photons, float)
        lam = self.mean_electrons(photons)
        e = rng.poisson(lam).astype(np.float64)
        np.minimum(e, self.full_well_e, out=e)
        if self.read_noise_e > 0:
            e += rng.normal(0.0, self.read_noise_e, size=e.shape)
        dn = np.rint(self._gain_for(photons) * e + self.dark_offset_dn)
        np.clip(dn, 0, self.max_dn, out=dn)
        return dn.astype(self.dtype)

    def to_dict(self) -> dict:
        d = asdict(self)
        d["mono_weights"] = list(self.mono_weights)
        d["colour_matrix"] = [list(r) for r in self.colour_matrix]
        d["white_balance"] = list(self.white_balance)
        d["effective_gain_dn_per_e"] = self.gain
        return d

    @classmethod
    def from_dict(cls, d: dict) -> SensorModel:
        d = dict(d)
        d.pop("effective_gain_dn_per_e", None)
        if "mono_weights" in d:
            d["mono_weights"] = tuple(d["mono_weights"])
        if "white_balance" in d:
            d["white_balance"] = tuple(d["white_balance"])
        if "colour_matrix" in d:
            d["colour_matrix"] = tuple(tuple(r) for r in d["colour_matrix"])
        return cls(**d)


def _is_numeric_seq(v, n: int) -> bool:
    if not isinstance(v, (tuple, list, np.ndarray)) or len(v) != n:
        return False
    return all(isinstance(x, (int, float, np.floating, np.integer)) and not isinstance(x, bool) for x in v)
