"""Synthetic images of shaded, anti-aliased spheres with known centres (helper of the tracker tests)."""
from __future__ import annotations

import numpy as np

#: seven saturated colours, hues >= 15 apart on OpenCV's 0..180 scale
COLOURS = [(255, 0, 0), (0, 255, 0), (0, 0, 255), (255, 255, 0), (0, 255, 255), (255, 0, 255), (255, 128, 0)]


def draw_spheres(shape, centres, radii, colours, background=(90, 90, 90), supersample=8,
                 light=(-0.5, -0.5, 0.7), ambient=0.6, image=None):
    """Render discs shaded like Lambertian spheres, anti-aliased by area-averaged supersampling.

    ``centres`` (N, 2) are (u, v) with the centre of pixel (0, 0) at (0, 0); a centre may lie
    outside the image. Later spheres are drawn over earlier ones, over ``image`` if given (else a
    uniform ``background``). Returns (H, W, 3) uint8 RGB.
    """
    H, W = shape
    s = supersample
    out = np.empty((H, W, 3), np.float32)
    out[:] = background if image is None else image
    L = np.asarray(light, float) / np.linalg.norm(light)
    for (u, v), r, c in zip(np.asarray(centres, float), radii, colours):
        x0, x1 = int(max(np.floor(u - r - 2), 0)), int(min(np.ceil(u + r + 3), W))
        y0, y1 = int(max(np.floor(v - r - 2), 0)), int(min(np.ceil(v + r + 3), H))
        if x0 >= x1 or y0 >= y1:
            continue
        big = np.repeat(np.repeat(out[y0:y1, x0:x1], s, axis=0), s, axis=1)
        # supersample centres: final pixel i covers [i - 1/2, i + 1/2]
        ys = y0 - 0.5 + (np.arange(big.shape[0]) + 0.5) / s
        xs = x0 - 0.5 + (np.arange(big.shape[1]) + 0.5) / s
        dx, dy = (xs[None, :] - u) / r, (ys[:, None] - v) / r
        rr = dx * dx + dy * dy
        inside = rr <= 1
        nz = np.sqrt(np.clip(1 - rr, 0, 1))
        shade = ambient + (1 - ambient) * np.clip(dx * L[0] + dy * L[1] + nz * L[2], 0, 1)
        big[inside] = (np.asarray(c, np.float32)[None, None] * shade[..., None])[inside]
        h, w = y1 - y0, x1 - x0
        out[y0:y1, x0:x1] = big.reshape(h, s, w, s, 3).mean(axis=(1, 3))
    return np.clip(np.round(out), 0, 255).astype(np.uint8)


def fill_rect(img, x0, y0, x1, y1, colour):
    """A copy of ``img`` with the pixel rectangle [x0, x1) x [y0, y1) painted (an occluder)."""
    out = img.copy()
    out[max(y0, 0):max(y1, 0), max(x0, 0):max(x1, 0)] = colour
    return out


