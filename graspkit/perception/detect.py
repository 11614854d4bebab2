"""Object detection: the ``Detector`` interface and a colour-segmentation detector for synthetic scenes.

A detector is any callable ``detector(rgb) -> list[Box]`` taking a ``(height, width, 3)`` uint8
image. A trained CNN (the paper used YOLO tiny v2) plugs in by wrapping its output into
:class:`Box` objects; the tracker only uses the box with the highest score to crop the images.

:class:`ColourSegmentationDetector` is **not** a learned detector: it thresholds the chromaticity
of each pixel against the object's known albedo and boxes the connected components. It is exact
on graspkit's synthetic renders (flat albedo, headlight shading) and meant for them only.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

from graspkit.errors import ConfigError


@dataclass(frozen=True)
class Box:
    """Axis-aligned image box ``[x0, x1) × [y0, y1)`` [px] (x = column, y = row) with a score in [0, 1]."""

    x0: int
    y0: int
    x1: int
    y1: int
    score: float

    def __post_init__(self) -> None:
        if self.x1 <= self.x0 or self.y1 <= self.y0:
            raise ConfigError("box", f"empty box ({self.x0}, {self.y0}, {self.x1}, {self.y1})")

    @property
    def area(self) -> int:
        """Number of pixels in the box."""
        return (self.x1 - self.x0) * (self.y1 - self.y0)

    def grown(self, margin: int, width: int, height: int) -> Box:
        """The box grown by ``margin`` px on each side, clipped to a ``width × height`` image."""
        return Box(
            max(self.x0 - margin, 0), max(self.y0 - margin, 0),
            min(self.x1 + margin, width), min(self.y1 + margin, height), self.score,
        )  # fmt: skip

    def touches_border(self, width: int, height: int, margin: int = 1) -> bool:
        """True when the box reaches within ``margin`` px of the image border (object cut off)."""
        return self.x0 < margin or self.y0 < margin or self.x1 > width - margin or self.y1 > height - margin


class Detector(Protocol):
    """Anything that maps an RGB image ``(h, w, 3) uint8`` to scored boxes (a CNN wrapper, ...)."""

    def __call__(self, rgb: NDArray[np.uint8]) -> list[Box]: ...


@dataclass(frozen=True, kw_only=True)
class ColourSegmentationDetector:
    """Built-in detector for graspkit's synthetic scenes: colour segmentation + connected components.

    A pixel belongs to the object when its chromaticity ``rgb / (r + g + b)`` is within
    ``tolerance`` (L1) of the albedo's and it is not darker than ``min_brightness``. Components
    smaller than ``min_pixels`` are dropped. The score of a box grows with its pixel count,
    ``n / (n + min_pixels)``, so the largest blob wins, as the most probable CNN box would.

    Attributes:
        colour: the object's albedo, RGB in [0, 1].
        tolerance: chromaticity L1 tolerance.
        min_brightness: minimum r + g + b of an object pixel, in [0, 3].
        min_pixels: smallest component kept [px, at full resolution].
        stride: segment every ``stride``-th pixel (faster; boxes are scaled back).
    """

    colour: tuple[float, float, float]
    tolerance: float = 0.08
    min_brightness: float = 0.15
    min_pixels: int = 40
    stride: int = 2

    def __post_init__(self) -> None:
        c = np.asarray(self.colour, dtype=float)
        if c.shape != (3,) or np.any(c < 0) or np.any(c > 1) or c.sum() <= 0:
            raise ConfigError("detector.colour", f"need 3 values in [0, 1], not all 0, got {self.colour}")
        if self.tolerance <= 0:
            raise ConfigError("detector.tolerance", f"must be > 0, got {self.tolerance}")
        if self.stride < 1 or self.min_pixels < 1:
            raise ConfigError("detector.stride", f"stride and min_pixels must be >= 1, got {self.stride}, {self.min_pixels}")

    def mask(self, rgb: NDArray[np.uint8]) -> NDArray[np.bool_]:
        """Object pixels of the (strided) image."""
        img = np.asarray(rgb)[:: self.stride, :: self.stride].astype(np.float32) * (1.0 / 255.0)
        total = img.sum(axis=-1)
        c = np.asarray(self.colour, dtype=np.float32)
        chroma = img / np.maximum(total, 1e-6)[..., None]
        dist = np.abs(chroma - c / c.sum()).sum(axis=-1)
        return (dist < self.tolerance) & (total >= self.min_brightness)

    def __call__(self, rgb: NDArray[np.uint8]) -> list[Box]:
        """Boxes of the object-coloured components, best first."""
        s = self.stride
        labels, n = ndimage.label(self.mask(rgb))
        if n == 0:
            return []
        counts = np.bincount(labels.ravel(), minlength=n + 1)[1:] * (s * s)
        h, w = np.asarray(rgb).shape[:2]
        boxes = []
        for k, sl in enumerate(ndimage.find_objects(labels)):  # one entry per component, not per pixel
            if sl is None or counts[k] < self.min_pixels:
                continue
            rows, cols = sl
            boxes.append(Box(
                cols.start * s, rows.start * s, min(cols.stop * s, w), min(rows.stop * s, h),
                float(counts[k] / (counts[k] + self.min_pixels)),
            ))  # fmt: skip
        return sorted(boxes, key=lambda b: -b.score)
