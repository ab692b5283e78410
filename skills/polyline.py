"""Distances from points to polylines, batched: shared by the model selection's tracking score
(skills/selection.py) and the demo-fidelity report (skills/fidelity.py)."""

import numpy as np

# points x spans x dims per block: bounds the (K, S, M - 1, d) temporaries (8 MB each) on a long
# unsegmented demo, where a 3000-frame piece would otherwise need gigabytes at once
BLOCK = 1 << 20


def nearest(points: np.ndarray, vertices: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distance of each point (K, S, d) to the polyline through vertices (K, M, d), and where on
    the polyline its nearest point lies, in vertex units (span i at parameter t: i + t, so 0 is
    the first vertex and M - 1 the last). Both (K, S). A polyline of one vertex is that point."""
    points, vertices = np.asarray(points, dtype=np.float64), np.asarray(vertices, dtype=np.float64)
    if vertices.shape[1] == 1:
        vertices = np.concatenate([vertices, vertices], axis=1)
    k, m, d = vertices.shape
    a, b = vertices[:, None, :-1], vertices[:, None, 1:]                # (K, 1, M-1, d)
    ab = b - a
    ab2 = np.maximum((ab * ab).sum(-1), 1e-30)
    block = max(1, BLOCK // (k * (m - 1) * d))
    distance, where = [], []
    for first in range(0, points.shape[1], block):
        ap = points[:, first:first + block, None] - a                   # (K, s, M-1, d)
        t = np.clip((ap * ab).sum(-1) / ab2, 0.0, 1.0)
        span_distance = np.linalg.norm(ap - t[..., None] * ab, axis=-1)
        span = span_distance.argmin(-1)[..., None]
        distance.append(np.take_along_axis(span_distance, span, -1)[..., 0])
        where.append(span[..., 0] + np.take_along_axis(t, span, -1)[..., 0])
    if not distance:
        return np.zeros(points.shape[:2]), np.zeros(points.shape[:2])
    return np.concatenate(distance, axis=1), np.concatenate(where, axis=1)


def distance(points: np.ndarray, vertices: np.ndarray) -> np.ndarray:
    """(K, S) distance of each point (K, S, d) to the polyline through vertices (K, M, d)."""
    return nearest(points, vertices)[0]


def point_at(vertices: np.ndarray, where: float) -> np.ndarray:
    """The point (d,) of the polyline through vertices (M, d) at `where` in vertex units."""
    if len(vertices) == 1:
        return vertices[0].copy()
    i = min(int(where), len(vertices) - 2)
    t = where - i
    return vertices[i] + t * (vertices[i + 1] - vertices[i])
