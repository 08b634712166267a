"""Conversions between regpipe's PointCloud and Open3D's."""

from __future__ import annotations

import numpy as np
from regpipe import PointCloud

from regpipe_open3d._library import o3d


def to_open3d(cloud: PointCloud):
    """An Open3D PointCloud with the same points (and normals, when present)."""
    # Open3D's bindings refuse read-only arrays, and regpipe's are read-only.
    out = o3d().geometry.PointCloud(o3d().utility.Vector3dVector(np.array(cloud.points)))
    if cloud.normals is not None:
        out.normals = o3d().utility.Vector3dVector(np.array(cloud.normals))
    return out


def from_open3d(cloud) -> PointCloud:
    normals = np.asarray(cloud.normals) if cloud.has_normals() else None
    return PointCloud(np.asarray(cloud.points), normals=normals)
