"""The coarse stage's feature step: voxel-downsample, PCA normals, orientation, FPFH, matches in feature space."""

from __future__ import annotations

from typing import Literal

import attrs
import numpy as np

from regpipe.builtins.samplers.basic import VoxelSampler
from regpipe.cloud import PointCloud
from regpipe.kit.features import fpfh
from regpipe.kit.kdtree import KDTreeIndex
from regpipe.kit.normals import orient_towards, pca_normals
from regpipe.memory import check_fits

Orientation = Literal["outward", "origin"]

#: Fewest correspondences a rigid motion can be fitted to.
MIN_CORRESPONDENCES = 3


@attrs.frozen
class Features:
    """A downsampled cloud, its oriented normals and FPFH features (points without a normal dropped)."""

    points: np.ndarray
    normals: np.ndarray
    features: np.ndarray


def cloud_features(points: np.ndarray, voxel: float, params) -> Features:
    """Voxel-downsample, estimate and orient normals, and compute FPFH, as the module docstring describes."""
    sampled = VoxelSampler(voxel).sample(PointCloud(points), None).points
    if len(sampled) < MIN_CORRESPONDENCES:
        return Features(sampled, np.zeros_like(sampled), np.zeros((len(sampled), 33)))
    k = min(max(params.normal_neighbours, params.feature_neighbours), len(sampled))
    check_fits(len(sampled) * k * 16, f"FPFH over {len(sampled)} points with {k} neighbours each "
                                      "(normal_neighbours, feature_neighbours)")  # distances and rows, 8 bytes each
    index = KDTreeIndex().build(sampled)
    _, rows = index.query_knn(sampled, min(params.normal_neighbours, len(sampled)),
                              max_distance=params.normal_radius_voxels * voxel)
    normals, valid = pca_normals(sampled, rows)
    viewpoint = sampled.mean(axis=0) if params.orientation == "outward" else np.zeros(3)
    normals = orient_towards(normals, sampled, viewpoint)
    if params.orientation == "outward":
        normals = -normals  # towards the centroid, turned round: away from it
    distances, rows = index.query_knn(sampled, min(params.feature_neighbours, len(sampled)),
                                      max_distance=params.feature_radius_voxels * voxel)
    features = fpfh(sampled, normals, rows, distances)
    keep = valid & (features.sum(axis=1) > 0)
    return Features(sampled[keep], normals[keep], features[keep])


def match_features(source: np.ndarray, target: np.ndarray, mutual: bool, ratio: float | None) -> np.ndarray:
    """(M x 2) rows (source, target) of nearest neighbours in feature space, mutual and ratio-tested as asked."""
    if len(source) == 0 or len(target) == 0:
        return np.zeros((0, 2), dtype=np.int64)
    k = 2 if ratio is not None and len(target) >= 2 else 1
    # 33-dimensional descriptors: a scipy tree of their own, not a 3-D neighbour index
    from scipy.spatial import cKDTree  # here, not at import: scipy.spatial takes 0.3-0.5 s to import

    distances, nearest = cKDTree(target).query(source, k=k, workers=-1)
    if k == 2:
        keep = distances[:, 0] < ratio * distances[:, 1]
        nearest = nearest[:, 0]
    else:
        keep = np.ones(len(source), dtype=bool)
    if mutual:
        _, back = cKDTree(source).query(target, k=1, workers=-1)
        keep &= back[nearest] == np.arange(len(source))
    rows = np.flatnonzero(keep)
    return np.stack([rows, nearest[rows]], axis=1).astype(np.int64)
