"""Coloured markers in one image: segmentation, blobs and their sub-pixel centroids.

The detection steps of :mod:`projective_servo.tracking` (whose docstring describes the method and
its measured accuracy): a marker's colour (:class:`MarkerSpec`) segmented in HSV
(:func:`segment`), the connected components gated by area, shape, roundness and the image border,
each with its centroid (:func:`detect_blobs`, :func:`fit_circle`). Following markers from frame
to frame is :mod:`projective_servo.tracking`'s.

Pixel coordinates: (u, v) = (column, row) with the centre of pixel (0, 0) at (0, 0).
"""
from __future__ import annotations

import colorsys
import math
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from .errors import InputError

__all__ = ['CENTROIDS', 'Blob', 'MarkerSpec', 'detect_blobs', 'fit_circle', 'hue_of_rgb', 'markers_from_arrays',
           'segment']

CENTROIDS = ('binary', 'soft')


def hue_of_rgb(rgb) -> float:
    """OpenCV hue (0..180, uint8 HSV convention) of an RGB colour given in 0..255."""
    r, g, b = (float(c) / 255.0 for c in rgb)
    return colorsys.rgb_to_hsv(r, g, b)[0] * 180.0


@dataclass(frozen=True)
class MarkerSpec:
    """Appearance of one marker and the gates its blob must pass.

    Attributes
    ----------
    id : int
        Marker id (the ``id`` field of ``/stereo/features``).
    rgb : tuple of 3 int
        Nominal colour, 0..255 (the lit colour; only its hue is used for segmentation).
    hue_tolerance : float
        Half-width of the accepted hue interval, on OpenCV's 0..180 hue scale. 7 (the value the
        tracker benchmark measures): two markers' intervals must not overlap, and red and orange
        (255, 128, 0) of the default marker set are 15.1 apart.
    min_saturation, min_value : int
        Lower bounds (0..255) of HSV saturation and value for a pixel to belong to the marker.
    min_area, max_area : float
        Accepted blob area in pixels.
    min_axis_ratio : float
        Lower bound of minor/major axis of the blob's second moments (1 for a disc): rejects
        merged and partly hidden blobs.
    """

    id: int
    rgb: tuple
    hue_tolerance: float = 7.0
    min_saturation: int = 80
    min_value: int = 40
    min_area: float = 8.0
    max_area: float = 5000.0
    min_axis_ratio: float = 0.7

    def __post_init__(self):
        rgb = tuple(int(c) for c in np.asarray(self.rgb).reshape(-1))
        if len(rgb) != 3 or not all(0 <= c <= 255 for c in rgb):
            raise InputError(f'marker {self.id}: rgb must be 3 values in 0..255, got {self.rgb!r}')
        object.__setattr__(self, 'rgb', rgb)
        object.__setattr__(self, 'id', int(self.id))
        if self.id < 0 or self.id > 0xFFFFFFFF:
            raise InputError(f'marker id {self.id} is not a uint32')
        _r, _g, _b = rgb
        if max(rgb) == 0 or (max(rgb) - min(rgb)) / max(rgb) * 255 < self.min_saturation:
            raise InputError(f'marker {self.id}: colour {rgb} is not saturated enough for hue segmentation '
                             f'(saturation must exceed min_saturation {self.min_saturation})')
        if not 0 < self.hue_tolerance < 90:
            raise InputError(f'marker {self.id}: hue_tolerance {self.hue_tolerance} not in (0, 90)')
        if not (0 <= self.min_saturation <= 255 and 0 <= self.min_value <= 255):
            raise InputError(f'marker {self.id}: min_saturation/min_value must be in 0..255')
        if not 0 < self.min_area < self.max_area:
            raise InputError(f'marker {self.id}: need 0 < min_area ({self.min_area}) < max_area ({self.max_area})')
        if not 0 <= self.min_axis_ratio <= 1:
            raise InputError(f'marker {self.id}: min_axis_ratio {self.min_axis_ratio} not in [0, 1]')

    @property
    def hue(self) -> float:
        """Nominal hue on OpenCV's 0..180 scale."""
        return hue_of_rgb(self.rgb)

    def hsv_ranges(self) -> list:
        """``[(lower (3,), upper (3,)), ...]`` for cv2.inRange on uint8 HSV (two if the hue wraps)."""
        h, tol = self.hue, self.hue_tolerance
        lo, hi = math.ceil(h - tol), math.floor(h + tol)
        s, v = int(self.min_saturation), int(self.min_value)
        pieces = []
        if lo < 0:
            pieces += [(lo + 180, 179), (0, hi)]
        elif hi > 179:
            pieces += [(lo, 179), (0, hi - 180)]
        else:
            pieces.append((lo, hi))
        return [(np.array([a, s, v], np.uint8), np.array([b, 255, 255], np.uint8)) for a, b in pieces]


def markers_from_arrays(ids: Sequence[int], colors: Sequence[int], **gates) -> list:
    """Marker specs from parallel arrays (the ROS parameter layout).

    Parameters
    ----------
    ids : sequence of int, length N
    colors : sequence of int, length 3N
        Flat r, g, b (0..255) per marker, in the order of ``ids``.
    **gates
        MarkerSpec fields shared by every marker (hue_tolerance, min_saturation, ...).

    Raises
    ------
    InputError
        On length mismatch, duplicate ids, or hue intervals of two markers overlapping.
    """
    ids = [int(i) for i in ids]
    colors = [int(c) for c in colors]
    if not ids:
        raise InputError('no markers configured (marker_ids is empty)')
    if len(colors) != 3 * len(ids):
        raise InputError(f'marker_colors has {len(colors)} values, expected 3 x {len(ids)} markers')
    if len(set(ids)) != len(ids):
        raise InputError(f'duplicate marker ids in {ids}')
    markers = [MarkerSpec(i, tuple(colors[3 * k:3 * k + 3]), **gates) for k, i in enumerate(ids)]
    for a in range(len(markers)):
        for b in range(a + 1, len(markers)):
            ma, mb = markers[a], markers[b]
            d = abs(ma.hue - mb.hue)
            d = min(d, 180 - d)
            if d <= ma.hue_tolerance + mb.hue_tolerance:
                raise InputError(f'markers {ma.id} {ma.rgb} and {mb.id} {mb.rgb}: hues {ma.hue:.1f} and '
                                 f'{mb.hue:.1f} are closer than the two hue tolerances; they would be confused')
    return markers


def segment(hsv: np.ndarray, marker: MarkerSpec) -> np.ndarray:
    """Binary mask (H, W) uint8 {0, 255} of the pixels of ``hsv`` (H, W, 3 uint8) with the marker's colour."""
    ranges = marker.hsv_ranges()
    mask = cv2.inRange(hsv, ranges[0][0], ranges[0][1])
    for lo, hi in ranges[1:]:
        mask = cv2.bitwise_or(mask, cv2.inRange(hsv, lo, hi))
    return mask


@dataclass
class Blob:
    u: float
    v: float
    area: float
    axis_ratio: float
    fill: float
    roundness: float     # fraction of boundary pixels on the fitted circle
    asymmetry: float     # px between the moment centroid and the boundary circle's centre
    touches_border: bool
    touches_window: bool


def _shape(mask: np.ndarray):
    """(area, cu, cv, axis_ratio, fill) of a {0,1} mask from its image moments."""
    m = cv2.moments(mask, binaryImage=True)
    area = m['m00']
    if area <= 0:
        return 0.0, np.nan, np.nan, 0.0, 0.0
    mu20, mu02, mu11 = m['mu20'] / area, m['mu02'] / area, m['mu11'] / area
    half_tr, det = 0.5 * (mu20 + mu02), mu20 * mu02 - mu11 * mu11
    disc = math.sqrt(max(half_tr * half_tr - det, 0.0))
    lmax, lmin = half_tr + disc, max(half_tr - disc, 0.0)
    ratio = math.sqrt(lmin / lmax) if lmax > 0 else 1.0
    # A filled ellipse of semi-axes a, b: area pi a b, variances a^2/4 and b^2/4 (plus the 1/12
    # of a pixel's own extent, which matters for small blobs).
    det_c = (lmax + 1 / 12) * (lmin + 1 / 12)
    fill = area / (4 * math.pi * math.sqrt(det_c)) if det_c > 0 else 0.0
    return area, m['m10'] / area, m['m01'] / area, ratio, fill


def _filled(component: np.ndarray):
    """(mask, contour): the component mask {0,1} with its holes (e.g. a specular highlight)
    filled, and its outer boundary pixels (K, 2) as (x, y)."""
    contours, _ = cv2.findContours(component, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    out = np.zeros_like(component)
    cv2.drawContours(out, contours, -1, 1, thickness=cv2.FILLED)
    contour = max(contours, key=len).reshape(-1, 2) if contours else np.zeros((0, 2), np.int32)
    return out, contour


def fit_circle(points: np.ndarray, inlier_tol: float = 0.75, iterations: int = 4):
    """Robust algebraic circle fit to boundary pixels.

    Kasa's linear least squares (x^2 + y^2 = 2 a x + 2 b y + c), refitted on the points within
    ``inlier_tol`` px of the circle until the inlier set stops changing.

    Parameters
    ----------
    points : ndarray (K, 2)

    Returns
    -------
    centre : ndarray (2,), radius : float, inlier_fraction : float
        NaN centre and radius, fraction 0, for fewer than 5 points or a degenerate set.
    """
    p = np.asarray(points, float)
    if len(p) < 5:
        return np.full(2, np.nan), math.nan, 0.0
    A = np.column_stack([2 * p, np.ones(len(p))])
    b = (p * p).sum(axis=1)
    keep = np.ones(len(p), bool)
    centre, radius = np.full(2, np.nan), math.nan
    for _ in range(iterations):
        Ak = A[keep]
        try:
            x = np.linalg.solve(Ak.T @ Ak, Ak.T @ b[keep])
        except np.linalg.LinAlgError:
            return np.full(2, np.nan), math.nan, 0.0
        centre, radius = x[:2], math.sqrt(max(x[2] + x[0] ** 2 + x[1] ** 2, 0.0))
        new = np.abs(np.hypot(p[:, 0] - centre[0], p[:, 1] - centre[1]) - radius) < inlier_tol
        if new.sum() < 5 or (new == keep).all():
            break
        keep = new
    return centre, radius, float(keep.mean())


def _soft_centroid(rgb: np.ndarray, filled: np.ndarray, x0: int, y0: int):
    """Centroid with edge pixels weighted by chroma relative to the blob's own chroma.

    Pixels of the (filled) blob get weight 1; pixels of a one-pixel ring around it get
    clip(chroma / c_ref, 0, 1), with c_ref the 25th percentile of the blob's chroma, which for an
    edge pixel mixing the marker with an achromatic background approximates its coverage.
    """
    c = rgb.max(axis=2).astype(np.float32) - rgb.min(axis=2).astype(np.float32)
    inside = filled.astype(bool)
    if not inside.any():
        return np.nan, np.nan
    c_ref = float(np.percentile(c[inside], 25))
    ring = cv2.dilate(filled, np.ones((3, 3), np.uint8)).astype(bool) & ~inside
    w = np.where(inside, 1.0, 0.0).astype(np.float32)
    if c_ref > 0:
        w[ring] = np.clip(c[ring] / c_ref, 0.0, 1.0)
    total = float(w.sum())
    ys, xs = np.mgrid[0:w.shape[0], 0:w.shape[1]]
    return float((w * xs).sum() / total) + x0, float((w * ys).sum() / total) + y0


def detect_blobs(rgb: np.ndarray, marker: MarkerSpec, window=None, hsv: np.ndarray | None = None,
                 centroid: str = 'binary', border_margin: int = 1) -> list:
    """Blobs of a marker's colour in (a window of) an image, with their shape figures.

    Parameters
    ----------
    rgb : ndarray (H, W, 3) uint8
    marker : MarkerSpec
    window : (x0, y0, x1, y1) or None
        Search window, half-open pixel ranges, already clipped to the image; None = full frame.
    hsv : ndarray (H, W, 3) uint8 or None
        The full image in HSV if already converted (full-frame search shares one conversion).

    Returns
    -------
    list of Blob
        Components passing the area gate (min_area .. max_area), in image coordinates.
    """
    H, W = rgb.shape[:2]
    x0, y0, x1, y1 = window if window is not None else (0, 0, W, H)
    if hsv is not None:
        hsv_w = hsv[y0:y1, x0:x1]
    else:
        hsv_w = cv2.cvtColor(np.ascontiguousarray(rgb[y0:y1, x0:x1]), cv2.COLOR_RGB2HSV)
    mask = segment(hsv_w, marker)
    wh, ww = mask.shape
    # labelling the whole frame costs ~3 ms; the marker's pixels are few: label only their box
    ox, oy, ow, oh = cv2.boundingRect(mask)
    if ow == 0 or oh == 0:
        return []
    cx0, cy0 = max(ox - 1, 0), max(oy - 1, 0)
    cx1, cy1 = min(ox + ow + 1, ww), min(oy + oh + 1, wh)
    crop = np.ascontiguousarray(mask[cy0:cy1, cx0:cx1])
    n, labels, stats, _ = cv2.connectedComponentsWithStats(crop, connectivity=8)
    ch, cw = crop.shape
    blobs = []
    for k in range(1, n):
        bx, by, bw, bh, area = (int(s) for s in stats[k])
        if area < marker.min_area or area > marker.max_area * 1.5:
            continue
        # one-pixel pad for the filled contour and the soft edge ring
        px0, py0 = max(bx - 1, 0), max(by - 1, 0)
        px1, py1 = min(bx + bw + 1, cw), min(by + bh + 1, ch)
        comp = (labels[py0:py1, px0:px1] == k).astype(np.uint8)
        filled, contour = _filled(comp)
        a, cu, cv_, ratio, fill = _shape(filled)
        if not marker.min_area <= a <= marker.max_area:
            continue
        # a whole sphere images as a (nearly) circular blob whose boundary circle is centred on
        # its centroid; a partly hidden one has a cut boundary off that circle and a shifted centroid
        centre, _, roundness = fit_circle(contour)
        asymmetry = math.hypot(centre[0] - cu, centre[1] - cv_) if roundness > 0 else math.inf
        # window coordinates of the padded patch and of the component's box
        qx0, qy0 = cx0 + px0, cy0 + py0
        bx, by = bx + cx0, by + cy0
        if centroid == 'soft':
            cu, cv_ = _soft_centroid(rgb[y0 + qy0:y0 + qy0 + filled.shape[0], x0 + qx0:x0 + qx0 + filled.shape[1]],
                                     filled, 0, 0)
        gx0, gy0 = x0 + bx, y0 + by
        m = border_margin
        touches_border = gx0 < m or gy0 < m or gx0 + bw > W - m or gy0 + bh > H - m
        touches_window = (bx == 0 and x0 > 0) or (by == 0 and y0 > 0) or \
                         (bx + bw == ww and x1 < W) or (by + bh == wh and y1 < H)
        blobs.append(Blob(cu + x0 + qx0, cv_ + y0 + qy0, a, ratio, fill, roundness, asymmetry,
                           touches_border, touches_window))
    return blobs


