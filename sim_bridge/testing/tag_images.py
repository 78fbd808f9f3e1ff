"""Synthetic images of printed tags with known corners (helper of the tag tests and benchmark).

Each tag (:func:`projective_servo.tags.tag_image`, a white quiet zone around it) is warped by the
homography that takes its black square's corners onto the given image corners, at ``supersample``
times the resolution, then area-averaged down: a camera's pixel integration, so every edge pixel
is a mixed pixel. The given corners are the truth.
"""
from __future__ import annotations

import cv2
import numpy as np

from projective_servo.tags import tag_image

MODULE_PX = 16
QUIET_MODULES = 2


def draw_tags(shape, tags, family='apriltag_36h11', background=128, noise=1.0, supersample=4, rng=None):
    """Render tags onto a uniform grey image; (H, W) uint8.

    ``tags`` is a list of (tag id, corners (4, 2)): the image positions (u, v), pixel centres at
    integers, of the black square's corners in the tag's own order (top left, top right, bottom
    right, bottom left of the printed tag). Gaussian noise of ``noise`` grey levels is added.
    """
    H, W = shape
    s = supersample
    big = np.full((H * s, W * s), float(background), np.float32)
    for tag_id, corners in tags:
        src = tag_image(family, tag_id, MODULE_PX, QUIET_MODULES).astype(np.float32)
        size = src.shape[0]
        a, b = QUIET_MODULES * MODULE_PX - 0.5, size - QUIET_MODULES * MODULE_PX - 0.5
        square = np.array([[a, a], [b, a], [b, b], [a, b]], np.float32)
        target = ((np.asarray(corners, np.float64) + 0.5) * s - 0.5).astype(np.float32)
        homography = cv2.getPerspectiveTransform(square, target)
        warped = cv2.warpPerspective(src, homography, (W * s, H * s), flags=cv2.INTER_LINEAR, borderValue=-1)
        mask = cv2.warpPerspective(np.ones_like(src), homography, (W * s, H * s), flags=cv2.INTER_LINEAR)
        big = big * (1 - mask) + np.where(warped < 0, 0, warped) * mask
    img = cv2.resize(big, (W, H), interpolation=cv2.INTER_AREA)
    if noise > 0:
        rng = rng if rng is not None else np.random.default_rng(0)
        img = img + rng.normal(0.0, noise, img.shape)
    return np.clip(np.round(img), 0, 255).astype(np.uint8)


def random_corners(rng, size_range=(40.0, 140.0), centre_box=((150.0, 150.0), (600.0, 420.0)), perspective=0.05):
    """Corners (4, 2) of a randomly placed, rotated, perspective-distorted square (pixels)."""
    size = rng.uniform(*size_range)
    centre = rng.uniform(*centre_box)
    angle = rng.uniform(0, 2 * np.pi)
    rot = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
    square = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]], float) * size / 2
    return square @ rot.T + rng.normal(0, perspective, (4, 2)) * size + centre
