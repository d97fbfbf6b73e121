"""The connected parts of a block: images joined by the points they share.

Two images are in one part when a chain of points, each measured in two
images of the chain or more, joins them (tie points, and GCPs and check
points measured in several images alike: every such point is adjusted as one
unknown position). A part that shares no point with the others is adjusted
on its own; without a GCP of its own nothing but the bias priors ties it to
the ground, and a check RMS over the whole block hides that part's errors.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import List, Tuple

import numpy as np

from .block import Problem, Role

#: How many images a message names per part.
FIRST_IMAGES = 8


@dataclass(frozen=True)
class Part:
    """One connected part of a block.

    Attributes
    ----------
    number : int
        1 for the part with the most images, then 2, ... (ties by the first
        image id).
    images : tuple of str
        Its image ids, sorted.
    n_points, n_control, n_check : int
        Its points, GCPs and check points.
    """

    number: int
    images: Tuple[str, ...]
    n_points: int
    n_control: int
    n_check: int

    def label(self) -> str:
        """"part 2 (images a, b)", at most FIRST_IMAGES ids named."""
        more = f" and {len(self.images) - FIRST_IMAGES} more" \
            if len(self.images) > FIRST_IMAGES else ""
        return f"part {self.number} (images {', '.join(self.images[:FIRST_IMAGES])}{more})"


def connected_parts(problem: Problem):
    """The connected parts of ``problem``'s block.

    Returns
    -------
    parts : list of Part
        In their numbering order.
    point_part : ndarray of int, shape (P,)
        The index into ``parts`` of every point.
    image_part : ndarray of int, shape (I,)
        The index into ``parts`` of every image.
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    n_img, n_pts = problem.n_images, problem.n_points
    # A bipartite graph: images are nodes 0..I-1, points I..I+P-1, one edge
    # per measurement.
    rows = problem.obs_image.astype(np.int64)
    cols = n_img + problem.obs_point.astype(np.int64)
    graph = coo_matrix((np.ones(rows.size), (rows, cols)), shape=(n_img + n_pts,) * 2)
    _, label = connected_components(graph, directed=False)
    image_label, point_label = label[:n_img], label[n_img:]
    ids = np.asarray(problem.image_ids, dtype=object)
    groups = {}
    for j, lab in enumerate(image_label.tolist()):
        groups.setdefault(lab, []).append(str(ids[j]))
    order = sorted(groups, key=lambda lab: (-len(groups[lab]), sorted(groups[lab])[0]))
    index = {lab: k for k, lab in enumerate(order)}
    point_part = np.array([index[v] for v in point_label.tolist()], dtype=int)
    image_part = np.array([index[v] for v in image_label.tolist()], dtype=int)
    parts = []
    for k, lab in enumerate(order):
        mine = point_part == k
        parts.append(Part(number=k + 1, images=tuple(sorted(groups[lab])),
                          n_points=int(mine.sum()),
                          n_control=int((mine & (problem.role == Role.CONTROL)).sum()),
                          n_check=int((mine & (problem.role == Role.CHECK)).sum())))
    return parts, point_part, image_part


def connectivity_warnings(parts: List[Part]) -> List[str]:
    """The warnings of a block's ``parts``: that it falls apart (more than
    one part), and each part without a GCP when another part has some."""
    if len(parts) < 2:
        return []
    out = [f"The block falls into {len(parts)} parts that share no point: "
           + "; ".join(f"{p.label()}: {p.n_points} points, {p.n_control} GCPs"
                       for p in parts)
           + ". Each part is adjusted on its own; the check RMS is given per part."]
    if any(p.n_control for p in parts):
        for p in parts:
            if not p.n_control:
                out.append(
                    f"The block's {p.label()} has no GCP and shares no point with the parts "
                    "that have: nothing but the bias priors ties its images to the ground, "
                    "and its points keep the vendor RPCs' errors. Measure tie points that join "
                    "it to the rest, or GCPs in it.")
    return out
