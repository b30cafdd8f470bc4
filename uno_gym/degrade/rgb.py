"""RGB corruptions: ``f(image, severity, rng) -> image`` on uint8 (H, W, 3) frames.

Each validates its inputs, works in float32 [0, 1], never modifies ``image``, draws randomness only from
``rng`` and returns a new uint8 array of the same shape. Parameters come from ``tables.RGB_TABLES``; pixel
sizes there are for 224-pixel images and are scaled by ``min(H, W) / 224`` (see ``kernels.scale``).
"""

from __future__ import annotations

import cv2
import numpy as np

from uno_gym.degrade.checks import check_rgb, check_rng, check_severity
from uno_gym.degrade.kernels import disk_kernel, motion_kernel, random_ellipses, random_rectangle, scale
from uno_gym.degrade.tables import RGB_TABLES
from uno_gym.degrade.textures import frost_bank, plasma_fractal, snow_layer

DIRT_COLOUR = np.array([0.09, 0.07, 0.05], np.float32)
"""Lens-dirt colour (RGB in [0, 1]): dark brown."""


def _params(name: str, image: np.ndarray, severity: int, rng: np.random.Generator):
    """Validate inputs and return this corruption's parameters at ``severity``."""
    check_rgb(image)
    sev = check_severity(severity)
    check_rng(rng)
    return RGB_TABLES[name][sev - 1]


def _to_float(image: np.ndarray) -> np.ndarray:
    return image.astype(np.float32) * np.float32(1.0 / 255.0)


def _to_uint8(x: np.ndarray) -> np.ndarray:
    return np.clip(x * 255.0 + 0.5, 0.0, 255.0).astype(np.uint8)


def gaussian_noise(image: np.ndarray, severity: int, rng: np.random.Generator) -> np.ndarray:
    """Additive Gaussian noise (sensor read noise)."""
    sigma = _params("gaussian_noise", image, severity, rng)
    x = _to_float(image)
    return _to_uint8(x + np.float32(sigma) * rng.standard_normal(x.shape, dtype=np.float32))


def shot_noise(image: np.ndarray, severity: int, rng: np.random.Generator) -> np.ndarray:
    """Poisson photon noise: ``Poisson(x * c) / c`` (low light)."""
    c = _params("shot_noise", image, severity, rng)
    return _to_uint8(rng.poisson(_to_float(image) * c).astype(np.float32) / np.float32(c))


def impulse_noise(image: np.ndarray, severity: int, rng: np.random.Generator) -> np.ndarray:
    """Salt-and-pepper noise: a fraction of channel values set to 0 or 255 (dead/hot pixels, bit errors)."""
    amount = _params("impulse_noise", image, severity, rng)
    u = rng.random(image.shape, dtype=np.float32)
    out = image.copy()
    out[u < amount * 0.5] = 0
    out[(u >= amount * 0.5) & (u < amount)] = 255
    return out


def motion_blur(image: np.ndarray, severity: int, rng: np.random.Generator) -> np.ndarray:
    """Camera-shake blur along a random direction in [-45, 45] degrees."""
    radius, sigma = _params("motion_blur", image, severity, rng)
    s = scale(image)
    kernel = motion_kernel(max(2.0, radius * s), max(0.5, sigma * s), rng.uniform(-45.0, 45.0))
    return _to_uint8(cv2.filter2D(_to_float(image), -1, kernel, borderType=cv2.BORDER_REFLECT))


def defocus_blur(image: np.ndarray, severity: int, rng: np.random.Generator) -> np.ndarray:
    """Out-of-focus blur: convolution with an anti-aliased disk (deterministic; ``rng`` is unused)."""
    radius, alias = _params("defocus_blur", image, severity, rng)
    kernel = disk_kernel(max(1.0, radius * scale(image)), alias)
    return _to_uint8(cv2.filter2D(_to_float(image), -1, kernel, borderType=cv2.BORDER_REFLECT))


def brightness(image: np.ndarray, severity: int, rng: np.random.Generator) -> np.ndarray:
    """Over-exposure: add ``c`` to the HSV value channel (deterministic)."""
    c = _params("brightness", image, severity, rng)
    hsv = cv2.cvtColor(_to_float(image), cv2.COLOR_RGB2HSV)
    hsv[..., 2] = np.clip(hsv[..., 2] + np.float32(c), 0.0, 1.0)
    return _to_uint8(cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB))


def contrast(image: np.ndarray, severity: int, rng: np.random.Generator) -> np.ndarray:
    """Low contrast: ``(x - mean) * c + mean`` with per-channel means (deterministic)."""
    c = _params("contrast", image, severity, rng)
    x = _to_float(image)
    mean = x.mean(axis=(0, 1), keepdims=True)
    return _to_uint8((x - mean) * np.float32(c) + mean)


def pixelate(image: np.ndarray, severity: int, rng: np.random.Generator) -> np.ndarray:
    """Low resolution: area-downsample by a factor then upsample with nearest neighbour (deterministic)."""
    factor = _params("pixelate", image, severity, rng)
    h, w = image.shape[:2]
    size = (max(1, round(w * factor)), max(1, round(h * factor)))
    small = cv2.resize(image, size, interpolation=cv2.INTER_AREA)
    # pixel-centre-aligned nearest: plain INTER_NEAREST shifts blocks, so mild factors looked worse
    return cv2.resize(small, (w, h), interpolation=cv2.INTER_NEAREST_EXACT)


def jpeg_compression(image: np.ndarray, severity: int, rng: np.random.Generator) -> np.ndarray:
    """JPEG artefacts: encode at low quality and decode (deterministic)."""
    quality = _params("jpeg_compression", image, severity, rng)
    bgr = np.ascontiguousarray(image[..., ::-1])
    ok, buf = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:  # pragma: no cover - OpenCV always encodes uint8 BGR
        raise RuntimeError("OpenCV failed to JPEG-encode the image")
    return np.ascontiguousarray(cv2.imdecode(buf, cv2.IMREAD_COLOR)[..., ::-1])


def fog(image: np.ndarray, severity: int, rng: np.random.Generator) -> np.ndarray:
    """Fog: add a plasma-fractal haze ``c0 * plasma`` (wibble decay ``c1``) and renormalise."""
    c0, c1 = _params("fog", image, severity, rng)
    h, w = image.shape[:2]
    x = _to_float(image)
    max_val = float(x.max())
    haze = plasma_fractal(max(h, w), c1, rng)[:h, :w, None]
    return _to_uint8((x + np.float32(c0) * haze) * np.float32(max_val / (max_val + c0)))


def frost(image: np.ndarray, severity: int, rng: np.random.Generator) -> np.ndarray:
    """Frost on the lens: ``x * c0 + frost * c1`` with a random crop/flip of a procedural ice texture."""
    c0, c1 = _params("frost", image, severity, rng)
    h, w = image.shape[:2]
    bank = frost_bank(h, w)
    tex = bank[int(rng.integers(len(bank)))]
    y0 = int(rng.integers(tex.shape[0] - h + 1))
    x0 = int(rng.integers(tex.shape[1] - w + 1))
    crop = tex[y0 : y0 + h, x0 : x0 + w]
    if rng.random() < 0.5:
        crop = crop[:, ::-1]
    if rng.random() < 0.5:
        crop = crop[::-1]
    return _to_uint8(_to_float(image) * np.float32(c0) + crop * np.float32(c1))


def snow(image: np.ndarray, severity: int, rng: np.random.Generator) -> np.ndarray:
    """Falling snow: grey-up the scene, then add streaky flakes (and their 180-degree rotation)."""
    p = _params("snow", image, severity, rng)
    h, w = image.shape[:2]
    x = _to_float(image)
    flakes = snow_layer(h, w, p, rng)
    grey = cv2.cvtColor(x, cv2.COLOR_RGB2GRAY)[..., None] * 1.5 + 0.5
    x = p.blend * x + (1.0 - p.blend) * np.maximum(x, grey)
    return _to_uint8(x + (flakes + flakes[::-1, ::-1])[..., None])


def blackout(image: np.ndarray, severity: int, rng: np.random.Generator) -> np.ndarray:
    """Camera blackout: a random rectangle of 50% / 75% of the frame at severity 1 / 2; all black from 3."""
    fraction = _params("blackout", image, severity, rng)
    if fraction >= 1.0:
        return np.zeros_like(image)
    rows, cols = random_rectangle(image.shape[:2], fraction, rng)
    out = image.copy()
    out[rows, cols] = 0
    return out


def signal_loss(image: np.ndarray, severity: int, rng: np.random.Generator) -> np.ndarray:
    """No signal: a random rectangle (50% / 75% of the frame at severity 1 / 2, all of it from 3) shows only
    uniform noise, independent per pixel and channel (a validation sensor failure, not a study condition)."""
    fraction = _params("signal_loss", image, severity, rng)
    rows, cols = random_rectangle(image.shape[:2], fraction, rng)
    out = image.copy()
    block = out[rows, cols]
    out[rows, cols] = rng.integers(0, 256, block.shape, dtype=np.uint8)
    return out


def flatline(image: np.ndarray, severity: int, rng: np.random.Generator) -> np.ndarray:
    """A stuck sensor: a random rectangle (50% / 75% at severity 1 / 2, the whole frame from 3) holds one mid-grey
    value (a validation sensor failure, not a study condition)."""
    fraction = _params("flatline", image, severity, rng)
    rows, cols = random_rectangle(image.shape[:2], fraction, rng)
    out = image.copy()
    out[rows, cols] = 128
    return out


def occlusion(image: np.ndarray, severity: int, rng: np.random.Generator) -> np.ndarray:
    """An opaque patch of random solid colour at a random place (an object stuck in front of the lens)."""
    side = _params("occlusion", image, severity, rng)
    h, w = image.shape[:2]
    ph, pw = max(1, round(h * side)), max(1, round(w * side))
    y0, x0 = int(rng.integers(h - ph + 1)), int(rng.integers(w - pw + 1))
    out = image.copy()
    out[y0 : y0 + ph, x0 : x0 + pw] = rng.integers(0, 256, 3, dtype=np.uint8)
    return out


def lens_dirt(image: np.ndarray, severity: int, rng: np.random.Generator) -> np.ndarray:
    """Dirt on the lens: a few blurry, semi-transparent dark blobs at random places."""
    p = _params("lens_dirt", image, severity, rng)
    radius = p.radius * min(image.shape[:2])
    mask = random_ellipses(image.shape[:2], p.blobs, radius, 0.4, rng)
    mask = cv2.GaussianBlur(mask, (0, 0), max(0.5, 0.4 * radius))
    alpha = (np.float32(p.opacity) * mask)[..., None]
    return _to_uint8(_to_float(image) * (1.0 - alpha) + DIRT_COLOUR * alpha)
