"""The study's acquisition (the trial-motion protocol, as an operator would run it) and teaching by showing."""
from __future__ import annotations

import numpy as np

from projective_servo.calibration import MIN_MARKERS, multi_angle_protocol, paper_protocol
from projective_servo.observations import Observations
from projective_servo.servo import average_frames

from ..world import StereoArmWorld

__all__ = ['FALLBACK_SCALES', 'PROTOCOLS', 'acquire', 'model_error_px', 'teach_goal']

#: Trial-motion protocols by name.
PROTOCOLS = {'paper': paper_protocol, 'multi': multi_angle_protocol}

#: Multiples of a trial offset tried, in order, when the protocol's pose loses the markers.
FALLBACK_SCALES = (-1.0, 0.75, -0.75, 0.5, -0.5)


def _seen(world: StereoArmWorld, q) -> int:
    world.set_joint_positions(q)
    left, right = world.true_projections()
    return int((np.isfinite(left).all(axis=1) & np.isfinite(right).all(axis=1)).sum())


def acquire(world: StereoArmWorld, zero_reference, protocol: str, sigma: float, rng) -> tuple[Observations, dict]:
    """Visit a protocol's poses and take one noisy frame of every marker at each.

    A pose leaving fewer than :data:`~projective_servo.calibration.MIN_MARKERS` markers in both
    images is replaced, as an operator would, by the first of the same trial motion reversed or
    shortened (:data:`FALLBACK_SCALES` of its offset from the zero reference) that keeps them in view
    and is not one of the protocol's poses; failing that it is dropped. (At ``bent_home`` the gripper leaves
    the images at -20 deg of joint 2; at the stretched ``home`` at +20 deg.)

    Returns
    -------
    Observations
    changes : dict
        ``replaced``: [(protocol pose, visited pose)] and ``dropped``: [protocol pose], in degrees.
    """
    kinds = list(world.joint_kinds)
    q0 = np.asarray(zero_reference, dtype=float)
    lo, hi = world.lower_limits, world.upper_limits
    poses = np.clip(PROTOCOLS[protocol](q0, kinds), lo, hi)
    visited: list = []
    changes: dict = {'replaced': [], 'dropped': []}
    for q in poses:
        chosen = q if _seen(world, q) >= MIN_MARKERS else None
        if chosen is None:
            for scale in FALLBACK_SCALES:
                alt = np.clip(q0 + scale * (q - q0), lo, hi)
                duplicate = any(np.allclose(alt, v, atol=1e-9) for v in (*visited, *poses))
                if not duplicate and _seen(world, alt) >= MIN_MARKERS:
                    chosen = alt
                    changes['replaced'].append((np.degrees(q).round(3).tolist(), np.degrees(alt).round(3).tolist()))
                    break
            else:
                changes['dropped'].append(np.degrees(q).round(3).tolist())
                continue
        visited.append(chosen)
    lefts, rights = [], []
    for q in visited:
        world.set_joint_positions(q)
        f = world.ideal_features(sigma, rng)
        lefts.append(f.left)
        rights.append(f.right)
    obs = Observations(list(zip(world.joint_names, kinds)), q0.copy(), np.array(visited), np.array(lefts),
                       np.array(rights))
    return obs, changes


def model_error_px(world: StereoArmWorld, model, q_start, q_goal, samples: int = 11) -> float:
    """RMS pixel error of ``model``'s predictions of all markers on the straight joint path start -> goal."""
    errs = []
    for a in np.linspace(0.0, 1.0, samples):
        q = q_start + a * (q_goal - q_start)
        world.set_joint_positions(q)
        tl, tr = world.true_projections()
        ids = world.marker_ids
        pl, pr = model.predict(q, ids)
        errs.append(np.concatenate([(pl - tl).ravel(), (pr - tr).ravel()]))
    e = np.concatenate(errs)
    e = e[np.isfinite(e)]
    return float(np.sqrt(np.mean(e ** 2))) if len(e) else float('nan')


def teach_goal(world: StereoArmWorld, q_goal, sigma: float, rng, frames: int):
    """The goal taught by showing: the mean of ``frames`` noisy frames at ``q_goal``."""
    world.set_joint_positions(q_goal)
    return average_frames([world.ideal_features(sigma, rng) for _ in range(frames)])
