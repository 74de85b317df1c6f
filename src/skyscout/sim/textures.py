"""Seeded, seamless (periodic) procedural textures for the simulated scenes.

Every texture is an (N, N, 3) uint8 RGB image that tiles without seams: all of its ingredients are
periodic with the image size (FFT-filtered white noise is periodic by construction, and every
rectangle or line is drawn with wrap-around indices). A texture is a material palette plus:

* low-frequency periodic noise (slow brightness variation, like uneven paint or wood),
* many wrapped rectangles and thin lines of contrasting palette colours at several scales, so every
  view of a surface shows many strong, well-separated corners for feature tracking,
* high-frequency periodic grain.

The same ``(scene_seed, surface_index, material)`` always gives a byte-identical image.
"""

from __future__ import annotations

from collections.abc import Sequence
from types import MappingProxyType

import cv2
import numpy as np

#: texture side length in pixels; one texture period covers ``TEXTURE_PERIOD_M`` metres
TEXTURE_SIZE_PX = 512
#: world size of one texture period on every surface, metres
TEXTURE_PERIOD_M = 1.5

# Material palettes, RGB 0-255: the first entry is the base colour, the others are accents with a
# clearly different luminance so corners stay strong in the grey image.
_PALETTES: MappingProxyType[str, tuple[tuple[int, int, int], ...]] = MappingProxyType(
    {
        "plaster": ((196, 190, 178), (84, 104, 136), (150, 62, 50), (52, 54, 58), (238, 232, 214), (116, 136, 84)),
        "concrete": ((150, 150, 144), (86, 88, 90), (206, 204, 196), (44, 46, 50), (176, 132, 92), (96, 120, 140)),
        "floor": ((148, 118, 86), (88, 64, 44), (206, 176, 134), (52, 44, 38), (172, 150, 116), (110, 120, 130)),
        "carpet": ((96, 100, 112), (50, 54, 64), (168, 170, 178), (140, 70, 60), (210, 196, 160), (70, 110, 90)),
        "wood": ((160, 112, 70), (98, 64, 40), (206, 158, 108), (62, 42, 28), (226, 196, 152), (120, 90, 60)),
        "fabric": ((72, 92, 132), (38, 48, 78), (146, 156, 186), (182, 84, 62), (230, 220, 196), (96, 140, 110)),
        "cardboard": ((182, 142, 96), (118, 88, 58), (224, 204, 164), (58, 48, 40), (44, 52, 122), (200, 60, 50)),
        "metal": ((140, 146, 152), (78, 84, 90), (204, 208, 212), (40, 42, 46), (182, 62, 42), (230, 190, 60)),
        "door": ((124, 44, 36), (78, 26, 20), (196, 154, 92), (36, 20, 16), (204, 96, 72), (236, 220, 190)),
    }
)


def material_names() -> list[str]:
    """Names of the known materials (palettes), sorted."""
    return sorted(_PALETTES)


def palette(material: str) -> np.ndarray:
    """(K, 3) float RGB palette of ``material`` (0-255); row 0 is the base colour."""
    if material not in _PALETTES:
        raise KeyError(material)
    return np.asarray(_PALETTES[material], dtype=np.float64)


def periodic_noise(rng: np.random.Generator, size: int, low_cycles: float, high_cycles: float) -> np.ndarray:
    """(size, size) zero-mean unit-variance noise band-limited to [low, high] cycles per image.

    White noise filtered in the Fourier domain, so the result is exactly periodic with period ``size``.
    """
    white = rng.standard_normal((size, size))
    fy = np.fft.fftfreq(size) * size  # cycles per image
    fx = np.fft.rfftfreq(size) * size
    radius = np.hypot(fy[:, None], fx[None, :])
    mask = (radius >= low_cycles) & (radius <= high_cycles)
    field = np.fft.irfft2(np.fft.rfft2(white) * mask, s=(size, size))
    std = field.std()
    return field / std if std > 0 else field


def _wrapped_fill(img: np.ndarray, x0: int, y0: int, w: int, h: int, colour: np.ndarray) -> None:
    """Fill a w x h rectangle at (x0, y0) into ``img`` (H, W, 3) in place, wrapping at the borders."""
    n_rows, n_cols = img.shape[:2]
    row_spans = _wrapped_spans(y0 % n_rows, min(h, n_rows), n_rows)
    col_spans = _wrapped_spans(x0 % n_cols, min(w, n_cols), n_cols)
    for r0, r1 in row_spans:
        for c0, c1 in col_spans:
            img[r0:r1, c0:c1] = colour


def _wrapped_spans(start: int, length: int, n: int) -> list[tuple[int, int]]:
    """[start, start + length) modulo n as at most two contiguous [a, b) index ranges."""
    end = start + length
    return [(start, end)] if end <= n else [(start, n), (0, end - n)]


def _accent(rng: np.random.Generator, pal: np.ndarray) -> np.ndarray:
    """A random accent colour (never the base) with a random brightness jitter."""
    colour = pal[rng.integers(1, len(pal))] if len(pal) > 1 else pal[0]
    return colour * rng.uniform(0.75, 1.2)


def _draw_rectangles(img: np.ndarray, rng: np.random.Generator, pal: np.ndarray, count: int,
                     min_px: float, max_px: float) -> None:
    """Draw ``count`` wrapped rectangles with log-uniform side lengths in [min_px, max_px]."""
    n = img.shape[0]
    sides = np.exp(rng.uniform(np.log(min_px), np.log(max_px), size=(count, 2))).astype(int) + 1
    corners = rng.integers(0, n, size=(count, 2))
    for (w, h), (x0, y0) in zip(sides, corners, strict=True):
        _wrapped_fill(img, int(x0), int(y0), int(w), int(h), _accent(rng, pal))


def _draw_lines(img: np.ndarray, rng: np.random.Generator, pal: np.ndarray, count: int) -> None:
    """Draw ``count`` thin wrapped horizontal or vertical lines (they cross into many corners)."""
    n = img.shape[0]
    for _ in range(count):
        length = int(rng.integers(n // 8, n // 2))
        width = int(rng.integers(2, 5))
        x0, y0 = (int(v) for v in rng.integers(0, n, size=2))
        w, h = (length, width) if rng.random() < 0.5 else (width, length)
        _wrapped_fill(img, x0, y0, w, h, _accent(rng, pal))


def make_texture(seed: int | Sequence[int], material: str, size: int = TEXTURE_SIZE_PX) -> np.ndarray:
    """(size, size, 3) uint8 RGB seamless texture of ``material``, fully determined by ``seed``.

    ``seed`` is an int or a sequence of non-negative ints (fed to ``numpy.random.SeedSequence``).
    Raises KeyError for an unknown material.
    """
    pal = palette(material)
    rng = np.random.default_rng(np.random.SeedSequence(seed))
    scale = size / TEXTURE_SIZE_PX
    img = np.empty((size, size, 3))
    img[:] = pal[0]
    img *= (1.0 + 0.10 * periodic_noise(rng, size, 1.0, 6.0))[..., None]
    _draw_rectangles(img, rng, pal, count=14, min_px=40 * scale, max_px=140 * scale)
    _draw_lines(img, rng, pal, count=24)
    _draw_rectangles(img, rng, pal, count=150, min_px=7 * scale, max_px=36 * scale)
    img *= (1.0 + 0.05 * periodic_noise(rng, size, size / 8, size / 2))[..., None]
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


def surface_seed(scene_seed: int, surface_index: int) -> tuple[int, int]:
    """The texture seed of surface ``surface_index`` in a scene compiled with ``scene_seed``."""
    if scene_seed < 0 or surface_index < 0:
        raise ValueError("seeds must be >= 0")
    return (int(scene_seed), int(surface_index))


def encode_png(rgb: np.ndarray) -> bytes:
    """PNG bytes of an (H, W, 3) uint8 RGB image (deterministic for a given OpenCV build)."""
    ok, buf = cv2.imencode(".png", np.ascontiguousarray(rgb[..., ::-1]))
    if not ok:
        raise RuntimeError("PNG encoding failed")
    return buf.tobytes()
