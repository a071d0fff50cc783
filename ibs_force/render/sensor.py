"""A camera's sensor and optics, applied in linear light to the area-coverage image.

The renderer gives, per pixel, the target's radiance (its grey level times the share of
the pixel it covers) and that coverage. A real camera adds, in this order (physics
notes §6, "What real cameras add"):

1. space that is not black, behind the target: a level ``background`` with a linear glow
   ``gradient`` across the frame (stray light, Earth's limb);
2. the optics' blur, a normalised kernel (it conserves light): a Gaussian PSF of
   ``psf_sigma_px``, a defocus disc of radius ``defocus_px`` and a motion smear of
   ``motion_px`` along ``motion_deg``, convolved together;
3. the sensor: a black level, Gaussian read noise, clipping at full scale (saturation)
   and quantisation to ``bits`` (8: uint8; 12: uint16 holding 0-4095; 16: uint16).

Every level is a fraction of full scale. The defaults are sharp and dark (no blur, no
background, no noise, 8 bits, a 2 % black level): the images of the earlier figures.
``Sensor.real_camera()`` is a typical real camera.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

BITS = (8, 12, 16)


@dataclass(frozen=True)
class Sensor:
    """Optics and sensor of a camera (see the module docstring).

    psf_sigma_px : Gaussian PSF sigma, pixels. defocus_px : radius of the defocus disc,
    pixels. motion_px, motion_deg : length (pixels) and direction (degrees from +u towards
    +v) of a linear smear. background : space level, fraction of full scale. gradient :
    change of the space level across the frame (fraction of full scale, corner to corner
    along ``gradient_deg``). noise : read noise sigma, fraction of full scale.
    black_level : the sensor's offset, fraction of full scale; default max(0.02, 4 noise)
    (keeps the noise of space unclipped, as a real sensor does). bits : 8, 12 or 16.
    seed : the noise's seed.
    """

    psf_sigma_px: float = 0.0
    defocus_px: float = 0.0
    motion_px: float = 0.0
    motion_deg: float = 0.0
    background: float = 0.0
    gradient: float = 0.0
    gradient_deg: float = 30.0
    noise: float = 0.0
    black_level: float | None = None
    bits: int = 8
    seed: int = 0

    def __post_init__(self) -> None:
        for name in (
            "psf_sigma_px",
            "defocus_px",
            "motion_px",
            "motion_deg",
            "background",
            "gradient",
            "gradient_deg",
            "noise",
        ):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v)):
                raise ValueError(f"sensor {name} must be a finite number, got {v!r}")
        if not (0 <= self.psf_sigma_px <= 20 and 0 <= self.defocus_px <= 50 and 0 <= self.motion_px <= 100):
            raise ValueError(
                "PSF sigma must lie in [0, 20] px, defocus radius in [0, 50] px, motion length in [0, 100] px"
            )
        if not (0 <= self.noise < 0.5):
            raise ValueError(f"noise must lie in [0, 0.5) of full scale, got {self.noise}")
        if not (0 <= self.background < 1 and 0 <= self.gradient < 1):
            raise ValueError("background and gradient must lie in [0, 1) of full scale")
        if not (0 <= self.offset < 0.5):
            raise ValueError(f"black level must lie in [0, 0.5) of full scale, got {self.offset}")
        if self.bits not in BITS:
            raise ValueError(f"bits must be one of {BITS}, got {self.bits}")

    @classmethod
    def real_camera(cls, **overrides) -> Sensor:
        """A good lens in focus on a machine-vision sensor: PSF sigma 0.6 px, read noise
        0.5 %, black level 3 %, 8 bits."""
        kw = dict(psf_sigma_px=0.6, noise=0.005, black_level=0.03, bits=8)
        kw.update(overrides)
        return cls(**kw)

    @property
    def offset(self) -> float:
        return max(0.02, 4 * self.noise) if self.black_level is None else float(self.black_level)

    @property
    def full_scale(self) -> int:
        return (1 << self.bits) - 1

    @property
    def blurred(self) -> bool:
        return self.psf_sigma_px > 0 or self.defocus_px > 0 or self.motion_px > 0


def blur_kernel(sensor: Sensor) -> np.ndarray | None:
    """The optics' normalised kernel (k, k) float64 (sum 1), or None for none: the
    Gaussian, the disc and the smear convolved together; the disc and the smear are
    sampled with 8 x 8 sub-pixel points per pixel."""
    parts = []
    if sensor.psf_sigma_px > 0:
        g = gaussian_taps(sensor.psf_sigma_px)
        parts.append(np.outer(g, g))
    if sensor.defocus_px > 0 or sensor.motion_px > 0:
        n = 8
        if sensor.defocus_px > 0:
            R = sensor.defocus_px
            r = int(math.ceil(R + 1))
            y, x = (np.mgrid[-r * n : (r + 1) * n, -r * n : (r + 1) * n] + 0.5) / n - 0.5
            parts.append(_bin((x**2 + y**2 <= R * R).astype(float), n))
        if sensor.motion_px > 0:
            L, a = sensor.motion_px, math.radians(sensor.motion_deg)
            r = int(math.ceil(L / 2 + 1))
            hi = np.zeros(((2 * r + 1) * n, (2 * r + 1) * n))
            t = np.linspace(-L / 2, L / 2, int(64 * L) + 1)
            cols = np.clip(np.floor((t * math.cos(a) + r + 0.5) * n).astype(int), 0, hi.shape[1] - 1)
            rows = np.clip(np.floor((t * math.sin(a) + r + 0.5) * n).astype(int), 0, hi.shape[0] - 1)
            np.add.at(hi, (rows, cols), 1.0)
            parts.append(hi.reshape(2 * r + 1, n, 2 * r + 1, n).sum(axis=(1, 3)))
    if not parts:
        return None
    k = parts[0]
    for p in parts[1:]:
        from scipy.signal import fftconvolve

        k = np.clip(fftconvolve(k, p), 0.0, None)
    return k / k.sum()


#: the sampled Gaussian's variance may fall short of sigma^2 by this share before its width
#: is widened to make it up (``matched_width``): the widening, half of it, would move no
#: level of a 16-bit image, and blurs of about a pixel and more keep their kernel exactly
SAMPLED_VAR_REL = 1e-6


def _sampled_var(width_px: float) -> float:
    """The variance, px^2, of a Gaussian of ``width_px`` sampled at whole pixels (its
    tails kept out to 12 widths: untruncated to rounding)."""
    x = np.arange(-int(math.ceil(12 * width_px)) - 2, int(math.ceil(12 * width_px)) + 3, dtype=float)
    g = np.exp(-0.5 * (x / width_px) ** 2)
    return float(np.dot(x * x, g) / g.sum())


def gaussian_taps(sigma_px: float) -> np.ndarray:
    """The Gaussian PSF's 1-D weights (2 r + 1,) for sigma_px > 0, 1 at the centre (not
    normalised: ``blur_kernel`` normalises the whole kernel): a Gaussian sampled at pixel
    centres (the image is already pixel-integrated, area coverage) out to
    r = max(1, ceil(4 sigma_px)) px, whose variance is sigma_px^2 (``matched_width``; the
    4-sigma cut of the widened one loses nothing that a level holds)."""
    width = matched_width(float(sigma_px))
    r = max(1, int(math.ceil(4 * sigma_px)))
    x = np.arange(-r, r + 1, dtype=float)
    return np.exp(-0.5 * (x / width) ** 2)


@lru_cache(maxsize=64)
def matched_width(sigma_px: float) -> float:
    """The width, px, of the Gaussian whose samples at whole pixels have the variance
    sigma_px^2. Sampled at its own sigma, a Gaussian narrower than about a pixel loses its
    blur (one pixel out it weighs exp(-1 / (2 sigma^2)) of the centre) and its variance
    falls short of sigma^2; the width is then widened until it holds (the kernel tends to
    (sigma^2 / 2, 1 - sigma^2, sigma^2 / 2) as sigma goes to 0, the discrete Gaussian's). From
    about a pixel up, where sampling keeps the variance (``SAMPLED_VAR_REL``), it is sigma."""
    if _sampled_var(sigma_px) >= sigma_px * sigma_px * (1.0 - SAMPLED_VAR_REL):
        return sigma_px
    from scipy.optimize import brentq

    # the sampled variance grows with the width; at sigma + 1 (over a pixel wide, sigma
    # below one) sampling keeps it, above sigma^2: a root lies between
    return float(
        brentq(lambda w: _sampled_var(w) - sigma_px * sigma_px, sigma_px, sigma_px + 1.0, xtol=1e-14, rtol=1e-14)
    )


def _bin(hi: np.ndarray, n: int) -> np.ndarray:
    h, w = hi.shape[0] // n, hi.shape[1] // n
    return hi.reshape(h, n, w, n).sum(axis=(1, 3))


def space_level(sensor: Sensor, width: int, height: int) -> np.ndarray | float:
    """Space's radiance over the frame, (h, w) float (or a float where it is uniform):
    ``background`` at the centre, changing linearly by ``gradient`` from one corner to the
    opposite one along ``gradient_deg``."""
    if sensor.gradient == 0:
        return float(sensor.background)
    a = math.radians(sensor.gradient_deg)
    du, dv = math.cos(a), math.sin(a)
    v, u = np.mgrid[:height, :width].astype(np.float32)
    s = (u - (width - 1) / 2) * du + (v - (height - 1) / 2) * dv
    span = abs(du) * (width - 1) + abs(dv) * (height - 1)
    return np.clip(sensor.background + sensor.gradient * s / max(span, 1.0), 0.0, None)


def expose(radiance: np.ndarray, coverage: np.ndarray, sensor: Sensor) -> np.ndarray:
    """What the camera records: radiance and coverage (h, w) float of the target, linear,
    fractions of full scale -> (h, w) uint8 (8 bits) or uint16 (12, 16 bits)."""
    import cv2

    h, w = radiance.shape
    img = radiance.astype(np.float32)
    bg = space_level(sensor, w, h)
    if np.any(np.asarray(bg) > 0):
        img = img + (1.0 - coverage.astype(np.float32)) * np.asarray(bg, np.float32)
    k = blur_kernel(sensor)
    if k is not None:
        img = cv2.filter2D(img, cv2.CV_32F, k.astype(np.float32), borderType=cv2.BORDER_REPLICATE)
    img = sensor.offset + (1.0 - sensor.offset) * img
    if sensor.noise > 0:
        rng = np.random.default_rng(sensor.seed)
        img = img + rng.normal(0.0, sensor.noise, img.shape).astype(np.float32)
    full = sensor.full_scale
    out = np.clip(np.rint(img * full), 0, full)
    return out.astype(np.uint8 if sensor.bits == 8 else np.uint16)


@dataclass(frozen=True)
class DepthSensor:
    """A depth camera registered to the image (RGB-D, flash lidar): z-depth along the
    optical axis, metres.

    noise_m : Gaussian noise sigma, metres. step_m : quantisation step, metres (0: none;
    a 16-bit PNG in millimetres has 0.001). min_share : a pixel returns a depth when at
    least this share of it is covered by the target (its depth is the covered part's mean:
    a mixed pixel at the silhouette); else no return (NaN). seed : the noise's seed.
    """

    noise_m: float = 0.0
    step_m: float = 0.0
    min_share: float = 0.5
    seed: int = 1

    def __post_init__(self) -> None:
        for name in ("noise_m", "step_m"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and 0 <= v <= 100):
                raise ValueError(f"depth {name} must be a number of metres in [0, 100], got {v!r}")
        if not 0 < self.min_share <= 1:
            raise ValueError(f"depth min_share must lie in (0, 1], got {self.min_share!r}")


def depth_readout(depth_sum: np.ndarray, share: np.ndarray, sensor: DepthSensor = DepthSensor()) -> np.ndarray:
    """The depth image, (h, w) float32 metres (NaN: no return), from the rendered mean of
    the sub-samples' depths ``depth_sum`` (0 for uncovered ones) and their covered
    ``share`` (``render.images.render_layers(with_depth=True)``)."""
    ok = share >= max(sensor.min_share, 1e-6)
    z = np.full(share.shape, np.nan, np.float64)
    z[ok] = depth_sum[ok] / share[ok]
    if sensor.noise_m > 0:
        z[ok] += np.random.default_rng(sensor.seed).normal(0.0, sensor.noise_m, int(ok.sum()))
    if sensor.step_m > 0:
        z = np.round(z / sensor.step_m) * sensor.step_m
    return z.astype(np.float32)
