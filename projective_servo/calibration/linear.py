"""The well-conditioned projective frame the calibration works in (stage 1).

The canonical cameras of eq. (3) put the reconstructed points anywhere in P^3; this frame sends a
plane far from all of them to infinity and then centres and scales them (a 4x4 T, ``M' = M @ T.T``),
so that every later stage sees finite, centred points.
"""
from __future__ import annotations

import numpy as np

from ..errors import CalibrationError
from ..projection import dehomogenize, similarity_conditioner

__all__ = ['conditioning_frame']


def conditioning_frame(M: np.ndarray) -> np.ndarray:
    """A 4x4 T putting homogeneous points (N, 4), all on one side of the plane at infinity, into a
    frame where they are finite, centred and of mean distance sqrt(3) (then ``M' = M @ T.T``).

    The plane sent to infinity is the mean direction of the (unit, sign-consistent) points, so it
    stays far from all of them.
    """
    U = M / np.linalg.norm(M, axis=1, keepdims=True)
    pi = U.mean(axis=0)
    pi /= np.linalg.norm(pi)
    if (U @ pi).min() <= 0.05:
        raise CalibrationError('the reconstructed points do not lie on one side of a plane '
                               '(inconsistent correspondences?)')
    # rows: an orthonormal basis of pi's complement, then pi
    _, _, Vt = np.linalg.svd(pi[None, :])
    T = np.vstack([Vt[1:], pi])
    return similarity_conditioner(dehomogenize(U @ T.T)) @ T
