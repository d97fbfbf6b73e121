"""Intersection geometry of a block's points: the largest angle between each
point's lines of sight (degrees) and the condition of its 3 x 3 normal block.
The planar method warns with it and the bundle refuses a block by it."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import numpy as np

from ..data.block import Problem, State, linearise
from ..geometry import detmath as dm
from ..geometry.angles import stacked_lines_of_sight
from ..geometry.rpcstack import stack_of
from .normal import _normal_sum


@dataclass(frozen=True)
class Geometry:
    """Per-point geometry: largest intersection angle (degrees) between the
    point's lines of sight, the condition number of its 3 x 3 normal block,
    and ``height_unit``: the height sigma of its intersection (metres) per
    pixel of measurement noise, the images held."""

    max_angle: np.ndarray
    condition: np.ndarray
    height_unit: Optional[np.ndarray] = None


def point_geometry(problem: Problem, state: State) -> Geometry:
    """Intersection angles and normal-block conditions of every point."""
    P = problem.n_points
    max_angle = max_intersection_angles(problem)
    # Unweighted: the measurements of a point share one a-priori sigma (by
    # its role), and a condition number does not change with a common scale.
    lin = linearise(problem, state)
    Npp = _normal_sum(problem.obs_point, lin.B, np.ones((problem.n_obs, 2)), lin.B, P)
    ev = np.linalg.eigvalsh(Npp)
    with np.errstate(divide="ignore", invalid="ignore"):
        cond = np.where(ev[:, 0] > 0, ev[:, 2] / ev[:, 0], np.inf)
    # The height sigma of the point's intersection per pixel of measurement
    # noise, with the images held (inf where the block is singular).
    unit = np.full(P, np.inf)
    reg = np.isfinite(cond) & (cond < 1e12)
    if reg.any():
        unit[reg] = np.sqrt(np.maximum(np.linalg.inv(Npp[reg])[:, 2, 2], 0.0))
    return Geometry(max_angle=max_angle, condition=cond, height_unit=unit)


def max_intersection_angles(problem: Problem) -> np.ndarray:
    """The largest intersection angle (degrees) between the lines of sight of
    every point's measurements, shape (P,); 0 for a point in one image."""
    P = problem.n_points
    d = stacked_lines_of_sight(stack_of(problem.rpcs), problem.obs_image, problem.sample,
                               problem.line)
    # The largest pairwise angle, vectorised over points: take each point's
    # ray farthest from its mean direction, then the largest angle to it (exact
    # for two rays, at least half the largest pairwise angle otherwise).
    mean = np.zeros((P, 3))
    for c in range(3):
        mean[:, c] = np.bincount(problem.obs_point, weights=np.nan_to_num(d[:, c]), minlength=P)
    mean /= np.maximum(np.linalg.norm(mean, axis=1, keepdims=True), 1e-300)
    cos_to_mean = np.clip(np.sum(d * mean[problem.obs_point], axis=1), -1, 1)
    cos_to_mean = np.where(np.isfinite(cos_to_mean), cos_to_mean, 2.0)
    order = np.lexsort((cos_to_mean, problem.obs_point))
    first = np.searchsorted(problem.obs_point[order], np.arange(P))
    far = order[np.minimum(first, order.size - 1)]
    cos_far = np.clip(np.sum(d * d[far[problem.obs_point]], axis=1), -1, 1)
    ang = np.degrees(dm.arccos(cos_far))
    max_angle = np.zeros(P)
    np.maximum.at(max_angle, problem.obs_point, np.where(np.isfinite(ang), ang, 0.0))
    return max_angle
