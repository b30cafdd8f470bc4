"""Severity tables for every corruption, as data in one place (index ``severity - 1``).

RGB values follow Hendrycks & Dietterich 2019 (ImageNet-C) on images in [0, 1]; sizes given in pixels
are for 224-pixel images and are rescaled by ``min(H, W) / 224`` at use (see ``kernels.scale``).
Depth values are in units of depth normalised by ``max_depth`` (so ``d / max_depth`` in [0, 1]).
"""

from __future__ import annotations

from typing import NamedTuple

SEVERITIES = (1, 2, 3, 4, 5)
REFERENCE_SIZE = 224
"""Image side (pixels) the ImageNet-C pixel sizes were chosen for."""


class SnowParams(NamedTuple):
    """ImageNet-C snow: flake field N(loc, scale), zoomed, thresholded, motion-blurred, blended."""

    loc: float
    scale: float
    zoom: float
    threshold: float
    blur_radius: float
    blur_sigma: float
    blend: float
    """Weight of the original image against its greyed-up version."""


class LensDirtParams(NamedTuple):
    """Blurry dark blobs: how many, radius as a fraction of ``min(H, W)``, peak opacity."""

    blobs: int
    radius: float
    opacity: float


class HolesParams(NamedTuple):
    """Missing-data patches: how many ellipses, mean radius as a fraction of ``min(H, W)``."""

    holes: int
    radius: float


RGB_TABLES: dict[str, tuple] = {
    # sigma of additive Gaussian noise
    "gaussian_noise": (0.08, 0.12, 0.18, 0.26, 0.38),
    # photon count scale c: Poisson(x * c) / c
    "shot_noise": (60.0, 25.0, 12.0, 5.0, 3.0),
    # salt-and-pepper amount (fraction of values replaced)
    "impulse_noise": (0.03, 0.06, 0.09, 0.17, 0.27),
    # (radius, sigma) in 224-pixel units; angle uniform in [-45, 45] degrees
    "motion_blur": ((10, 3), (15, 5), (15, 8), (15, 12), (20, 15)),
    # added to the HSV value channel
    "brightness": (0.1, 0.2, 0.3, 0.4, 0.5),
    # fraction of the frame's area blacked out (a random rectangle; 1.0 = the whole frame)
    "blackout": (0.5, 0.75, 1.0, 1.0, 1.0),
    # fraction of the frame's area that carries no signal, only uniform noise (a random rectangle)
    "signal_loss": (0.5, 0.75, 1.0, 1.0, 1.0),
    # fraction of the frame's area stuck at one mid-grey value (a random rectangle)
    "flatline": (0.5, 0.75, 1.0, 1.0, 1.0),
    # contrast factor c: (x - mean) * c + mean
    "contrast": (0.4, 0.3, 0.2, 0.1, 0.05),
    # (disk radius in 224-pixel units, alias blur sigma)
    "defocus_blur": ((3, 0.1), (4, 0.5), (6, 0.5), (8, 0.5), (10, 0.5)),
    # resize factor before resizing back up
    "pixelate": (0.6, 0.5, 0.4, 0.3, 0.25),
    # JPEG quality
    "jpeg_compression": (25, 18, 15, 10, 7),
    # (c0, c1): x + c0 * plasma(wibble decay c1), rescaled by max / (max + c0).
    # ImageNet-C has c0 = 2.5 at severity 4 (same as 3); 2.75 keeps the distance from clean increasing.
    "fog": ((1.5, 2.0), (2.0, 2.0), (2.5, 1.7), (2.75, 1.5), (3.0, 1.4)),
    # (c0, c1): x * c0 + frost * c1. ImageNet-C has c1 = .7, .75 at severities 4, 5; with c0 falling and
    # c1 flat the frosted pixels got *closer* to clean, so c1 rises by at least c0's fall (.75, .8).
    "frost": ((1.0, 0.4), (0.8, 0.6), (0.7, 0.7), (0.65, 0.75), (0.6, 0.8)),
    "snow": (
        SnowParams(0.1, 0.3, 3.0, 0.5, 10, 4, 0.8),
        # ImageNet-C loc .2: its many small flakes out-scored severity 3's fewer large ones; .15 keeps order
        SnowParams(0.15, 0.3, 2.0, 0.5, 12, 4, 0.7),
        SnowParams(0.55, 0.3, 4.0, 0.9, 12, 8, 0.7),
        SnowParams(0.55, 0.3, 4.5, 0.85, 12, 8, 0.65),
        SnowParams(0.55, 0.3, 2.5, 0.85, 12, 12, 0.55),
    ),
    # side of the opaque square-ish patch as a fraction of each image side (area 4% .. 36%)
    "occlusion": (0.2, 0.3, 0.4, 0.5, 0.6),
    "lens_dirt": (
        LensDirtParams(2, 0.08, 0.5),
        LensDirtParams(3, 0.10, 0.6),
        LensDirtParams(4, 0.12, 0.7),
        LensDirtParams(5, 0.14, 0.75),
        LensDirtParams(6, 0.16, 0.8),
    ),
}
"""RGB corruption name -> per-severity parameters."""

DEPTH_TABLES: dict[str, tuple] = {
    # sigma of additive Gaussian noise on d / max_depth
    "gaussian_noise": (0.02, 0.04, 0.06, 0.08, 0.10),
    # Poisson(d_norm * c) / c
    "shot_noise": (60.0, 25.0, 12.0, 5.0, 3.0),
    # fraction of pixels replaced: half by max_depth (salt), half by 0 (pepper)
    "impulse_noise": (0.03, 0.06, 0.09, 0.17, 0.27),
    "holes": (
        HolesParams(1, 0.05),
        HolesParams(2, 0.07),
        HolesParams(3, 0.09),
        HolesParams(4, 0.11),
        HolesParams(6, 0.13),
    ),
    # number of levels over [0, max_depth]
    "quantization": (64, 32, 16, 8, 4),
    # fraction of pixels set to 0 (no return)
    "dropout": (0.05, 0.1, 0.2, 0.3, 0.5),
    # fraction of the frame's area that returns uniform random ranges over [0, max_depth) (a random rectangle)
    "signal_loss": (0.5, 0.75, 1.0, 1.0, 1.0),
    # fraction of the frame's area stuck at half of max_depth (a random rectangle)
    "flatline": (0.5, 0.75, 1.0, 1.0, 1.0),
}
"""Depth corruption name -> per-severity parameters (normalised-depth units)."""
