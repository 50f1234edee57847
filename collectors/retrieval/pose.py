"""MT3's pose estimation: the relative pose Δ between a demo's object cloud and the live one.

Vitiello, Dreczkowski, Johns, "Learning a Thousand Tasks in a Day" (Sci. Robotics 2025):
the alignment phase moves the end effector to ``Δ · T_WE*`` (the demo's bottleneck pose
carried to the live object), with Δ from the two segmented clouds: centre both, try a set of
yaw hypotheses, refine each by ICP, keep the lowest inlier RMSE, and project to 4-DoF
(x, y, z, yaw): objects rest on a table, so roll and pitch only add error.

Here the ICP is point-to-point with the 4-DoF constraint inside the solve (``dof=4``: a 2-D
Kabsch on x-y plus the mean z offset), not a 6-DoF fit projected afterwards; ``dof=6`` is
the plain 6-DoF fit (Arun et al. 1987 / Kabsch) for objects that may tilt. Correspondences
come from scipy's KD-tree. Why not small-gicp or open3d: the 4-DoF solve is ten lines, the
clouds are a few hundred voxels, and it keeps the dependency list short (docs/ARCHITECTURE.md).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

__all__ = ["PoseEstimate", "estimate_pose", "icp", "kabsch", "normals", "transfer_pose", "voxel_downsample", "yaw_transform"]

#: Fewer points than this after downsampling and the cloud cannot constrain a pose.
MIN_POINTS = 20


def voxel_downsample(points: np.ndarray, voxel: float) -> np.ndarray:
    """The centroid of the points in each occupied ``voxel``-metre cell, ``[M, 3]``."""
    points = _cloud(points, "points", minimum=1)
    if voxel <= 0:
        return points
    keys = np.floor(points / voxel).astype(np.int64)
    _, inverse, counts = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
    sums = np.zeros((len(counts), 3))
    np.add.at(sums, inverse.reshape(-1), points)
    return sums / counts[:, None]


def yaw_transform(yaw: float, translation=(0.0, 0.0, 0.0)) -> np.ndarray:
    """``[4, 4]``: a rotation by ``yaw`` about world z, then ``translation``."""
    c, s = np.cos(yaw), np.sin(yaw)
    T = np.eye(4)
    T[:2, :2] = [[c, -s], [s, c]]
    T[:3, 3] = translation
    return T


def kabsch(source: np.ndarray, target: np.ndarray, dof: int = 6) -> np.ndarray:
    """The rigid ``T`` ``[4, 4]`` minimising ``Σ ||T·source_i − target_i||²`` over paired points.

    ``dof=6``: any rotation (SVD of the 3×3 cross-covariance, with the reflection fix);
    ``dof=4``: a rotation about z only (the same on the x-y components) and any translation.
    """
    if dof not in (4, 6):
        raise ValueError(f"kabsch: dof must be 4 (x, y, z, yaw) or 6, got {dof}")
    cs, ct = source.mean(0), target.mean(0)
    a, b = source - cs, target - ct
    T = np.eye(4)
    if dof == 6:
        U, _, Vt = np.linalg.svd(a.T @ b)
        D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T))])
        T[:3, :3] = Vt.T @ D @ U.T
    else:  # yaw = atan2(Σ a × b, Σ a · b) on the x-y components
        yaw = np.arctan2((a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]).sum(), (a[:, :2] * b[:, :2]).sum())
        T[:3, :3] = yaw_transform(yaw)[:3, :3]
    T[:3, 3] = ct - T[:3, :3] @ cs
    return T


def _apply(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    return points @ T[:3, :3].T + T[:3, 3]


def normals(points: np.ndarray, k: int = 10, tree: cKDTree | None = None) -> np.ndarray:
    """Unit surface normals ``[N, 3]``: the least-variance axis of each point's ``k`` neighbours (sign arbitrary)."""
    tree = tree if tree is not None else cKDTree(points)
    _, idx = tree.query(points, k=min(k, len(points)))
    nb = points[idx] - points[idx].mean(1, keepdims=True)
    _, _, Vt = np.linalg.svd(nb, full_matrices=False)
    return Vt[:, -1, :]


def _point_to_plane(p: np.ndarray, q: np.ndarray, n: np.ndarray, dof: int) -> np.ndarray:
    """One linearised point-to-plane step: the small rigid ``T`` minimising ``Σ (n_i · (T p_i − q_i))²``.

    With ``R ≈ I + [ω]×`` the residual is ``n·(p − q) + (p × n)·ω + n·t``: linear least squares in
    ``(ω, t)`` (``dof=6``) or in ``(ω_z, t)`` (``dof=4``); the rotation is then re-orthonormalised.
    """
    A = np.concatenate([np.cross(p, n), n], 1)  # [N, 6]: d r / d(ω, t)
    if dof == 4:
        A = A[:, 2:]  # ω_z and t only
    b = -(n * (p - q)).sum(1)
    x, *_ = np.linalg.lstsq(A, b, rcond=None)
    w = np.zeros(3)
    if dof == 4:
        w[2], t = x[0], x[1:]
    else:
        w, t = x[:3], x[3:]
    angle = np.linalg.norm(w)
    K = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])
    R = np.eye(3) if angle < 1e-12 else (np.eye(3) + np.sin(angle) / angle * K
                                        + (1 - np.cos(angle)) / angle**2 * K @ K)  # Rodrigues
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    return T


def icp(source: np.ndarray, target: np.ndarray, init: np.ndarray | None = None, *, dof: int = 4,
        iterations: int = 30, max_correspondence: float = 0.02, tree: cKDTree | None = None,
        target_normals: np.ndarray | None = None, tolerance: float = 1e-6) -> tuple[np.ndarray, float, float]:
    """ICP from ``init``; returns ``(T, inlier RMSE, fitness)``.

    Each iteration pairs every source point with its nearest target point, keeps the pairs
    closer than ``max_correspondence`` (the inliers) and solves for the update on them:
    point-to-plane when ``target_normals`` are given (Chen & Medioni 1992: the pairs may slide
    along the surface, which partial views of the same object need), else point-to-point
    (:func:`kabsch`). ``fitness`` is the inlier fraction of the source points. The best iterate
    (most inliers, then lowest RMSE) is returned, the start included: on a thin object with few
    points, an ill-conditioned point-to-plane step can jump away, and must not lose a good start.
    """
    tree = tree if tree is not None else cKDTree(target)
    T = np.eye(4) if init is None else np.array(init, dtype=np.float64)
    prev = np.inf
    best = (-1.0, np.inf, T)

    def score(T):
        dist, idx = tree.query(_apply(T, source), distance_upper_bound=max_correspondence)
        inlier = np.isfinite(dist)
        rmse = float(np.sqrt(np.mean(dist[inlier] ** 2))) if inlier.any() else np.inf
        return float(inlier.mean()), rmse, dist, idx, inlier

    for _ in range(iterations):
        fitness, rmse, dist, idx, inlier = score(T)
        if (fitness, -rmse) > (best[0], -best[1]):
            best = (fitness, rmse, T)
        if inlier.sum() < 3:
            break
        p, j = _apply(T, source)[inlier], idx[inlier]
        step = kabsch(p, target[j], dof) if target_normals is None else _point_to_plane(p, target[j], target_normals[j], dof)
        T = step @ T
        if abs(prev - rmse) < tolerance:
            break
        prev = rmse
    fitness, rmse, *_ = score(T)
    if (fitness, -rmse) > (best[0], -best[1]):
        best = (fitness, rmse, T)
    return best[2], best[1], best[0]


@dataclass
class PoseEstimate:
    """``T`` ``[4, 4]``: maps the demo cloud onto the live one (Δ); ``rmse`` (m) and ``fitness``
    (inlier fraction) of the chosen hypothesis; ``yaw_init`` the hypothesis it came from."""

    T: np.ndarray
    rmse: float
    fitness: float
    yaw_init: float


def estimate_pose(demo_cloud: np.ndarray, live_cloud: np.ndarray, *, dof: int = 4, voxel: float = 0.005,
                  yaw_hypotheses: int = 24, iterations: int = 30, max_correspondence: float = 0.02,
                  min_fitness: float = 0.5, coarse_iterations: int = 8, refine: int = 3,
                  point_to_plane: bool = True, prefer_yaw: float | None = None,
                  symmetry_tolerance: float = 0.15) -> PoseEstimate:
    """Δ with ``Δ · demo_cloud ≈ live_cloud`` (MT3's centroid + yaw search + ICP, 4-DoF by default).

    Args:
        demo_cloud, live_cloud: ``[N, 3]`` world-frame points of the object (segmented).
        dof: 4 (x, y, z, yaw: objects resting on a table, as MT3) or 6.
        voxel: downsampling cell (MT3: 5 mm).
        yaw_hypotheses: initial yaws, evenly spaced over 2π, each with the centroids matched;
            each runs ``coarse_iterations`` ICP steps on clouds downsampled at ``2 * voxel``, and
            the ``refine`` best run to convergence (``iterations``) at ``voxel``.
        max_correspondence: inlier distance of the fine ICP (m; twice this for the coarse one).
        point_to_plane: refine point-to-plane (normals of the live cloud), else point-to-point.
        min_fitness: hypotheses whose inlier fraction is below this fraction of the best one's
            are not considered; among the rest the lowest inlier RMSE wins.
        prefer_yaw: for symmetric objects (a box fits itself turned by π, a bowl at any yaw):
            among hypotheses within ``symmetry_tolerance`` (a fraction) of the lowest RMSE, take
            the one whose yaw is nearest ``prefer_yaw`` (rad) — objects rest near the demo's
            orientation. ``None``: the lowest RMSE, always.

    Raises:
        ValueError: a cloud with fewer than :data:`MIN_POINTS` voxels (the object is out of
            view or not segmented), or not ``[N, 3]`` / not finite.
    """
    src = voxel_downsample(_cloud(demo_cloud, "demo_cloud", minimum=1), voxel)
    dst = voxel_downsample(_cloud(live_cloud, "live_cloud", minimum=1), voxel)
    for name, cloud in (("demo_cloud", src), ("live_cloud", dst)):
        if len(cloud) < MIN_POINTS:
            raise ValueError(f"estimate_pose: {name} has {len(cloud)} voxels of {voxel * 1000:.0f} mm after "
                             f"downsampling, need >= {MIN_POINTS}: the object is out of view or its mask is empty; "
                             "check the camera and the segmentation")
    # coarse: every yaw hypothesis (centroids matched) for a few ICP steps on 2x coarser clouds;
    # fine: the `refine` best of them to convergence at full resolution
    coarse_src, coarse_dst = voxel_downsample(src, 2 * voxel), voxel_downsample(dst, 2 * voxel)
    coarse_tree, tree = cKDTree(coarse_dst), cKDTree(dst)
    dst_normals = normals(dst, tree=tree) if point_to_plane else None
    cs, ct = src.mean(0), dst.mean(0)
    coarse = []
    for yaw in np.arange(yaw_hypotheses) * (2 * np.pi / yaw_hypotheses):
        init = yaw_transform(yaw)
        init[:3, 3] = ct - init[:3, :3] @ cs  # centroids matched
        T, rmse, fitness = icp(coarse_src, coarse_dst, init, dof=dof, iterations=coarse_iterations,
                               max_correspondence=2 * max_correspondence, tree=coarse_tree)
        coarse.append(PoseEstimate(T, rmse, fitness, float(yaw)))
    ranked = _pick(coarse, min_fitness)
    if prefer_yaw is not None:  # the preferred symmetric twin is refined too, whatever its rank
        first = _prefer(ranked, prefer_yaw, symmetry_tolerance)
        ranked = [first] + [c for c in ranked if c is not first]
    results = []
    for c in ranked[:refine]:
        T, rmse, fitness = icp(src, dst, c.T, dof=dof, iterations=iterations, max_correspondence=max_correspondence,
                               tree=tree, target_normals=dst_normals)
        results.append(PoseEstimate(T, rmse, fitness, c.yaw_init))
    ranked = _pick(results, min_fitness)
    return ranked[0] if prefer_yaw is None else _prefer(ranked, prefer_yaw, symmetry_tolerance)


def _prefer(ranked: list[PoseEstimate], yaw: float, tolerance: float) -> PoseEstimate:
    """Among ``ranked`` (lowest RMSE first), those within ``tolerance`` of the best RMSE; the one nearest ``yaw``."""
    near = [e for e in ranked if e.rmse <= ranked[0].rmse * (1 + tolerance)]
    gap = lambda e: abs((np.arctan2(e.T[1, 0], e.T[0, 0]) - yaw + np.pi) % (2 * np.pi) - np.pi)  # noqa: E731
    return min(near, key=gap)


def _pick(estimates: list[PoseEstimate], min_fitness: float) -> list[PoseEstimate]:
    """Hypotheses with at least ``min_fitness`` of the best inlier fraction, lowest RMSE first."""
    best_fit = max(e.fitness for e in estimates)
    good = [e for e in estimates if e.fitness >= min_fitness * best_fit and np.isfinite(e.rmse)]
    return sorted(good or estimates, key=lambda e: e.rmse)


def transfer_pose(delta: np.ndarray, T_WE_demo: np.ndarray) -> np.ndarray:
    """The live bottleneck pose ``Δ · T_WE*``: the demo's end-effector pose carried with its object."""
    delta, T = np.asarray(delta, dtype=np.float64), np.asarray(T_WE_demo, dtype=np.float64)
    if delta.shape != (4, 4) or T.shape[-2:] != (4, 4):
        raise ValueError(f"transfer_pose: need [4, 4] poses, got {delta.shape} and {T.shape}")
    return delta @ T


def _cloud(points, name: str, minimum: int = 0) -> np.ndarray:
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[-1] != 3:
        raise ValueError(f"{name} must be [N, 3] points, got shape {points.shape}")
    if len(points) < minimum:
        raise ValueError(f"{name} is empty: the object is out of view or its mask is empty")
    if not np.isfinite(points).all():
        raise ValueError(f"{name} holds non-finite points: drop invalid depth pixels first (depth_to_points does)")
    return points
