"""A synthetic spinning LiDAR in a small analytic street scene: sparse rings whose spacing grows with range.

    python benchmarks/lidar_rings.py [--sensor vlp16|hdl32] [--seed 0]    # prints a pair's sizes and its truth

What it models: a multi-beam scanner (``SENSORS``: a Velodyne VLP-16, 16 beams from -15 to +15 degrees, or an
HDL-32, 32 beams from -30.67 to +10.67 degrees) mounted ``height`` metres above the ground, turning through 360
degrees in fixed azimuth steps, each beam a ray cast against an analytic scene: the ground plane z = 0, buildings
and walls as boxes (turned about z), poles and trees as vertical cylinders.  Each ray returns its first hit within
[min_range, max_range], its range perturbed by Gaussian noise (``range_noise``, metres).  So, as with a real
scanner, the ground shows as concentric rings, further apart the further out, and a surface is sampled densely
along a ring and sparsely across rings; nothing is seen behind an object or beyond the range.  Not modelled:
intensity, beam divergence, motion during a sweep (each scan is taken from one pose), dropouts, multiple returns.

``pair`` scans the same scene from two poses, A and B (B some distance forward of A and turned by a yaw) and
returns (source, target, truth): the scan from B (source) and from A (target), each in its own sensor frame, and
the RigidTransform mapping source points into the target's frame, as regpipe's problems do.  ``voxelised`` thins a
pair's clouds with regpipe's ``voxel(size=0.25)`` sampler, the voxel size a LiDAR odometry would use.
numpy (and regpipe for the transform and the sampler) only.
"""

from __future__ import annotations

import argparse

import numpy as np

import regpipe

#: Beam elevations (degrees) and azimuth step (degrees, at 10 Hz) of the scanners modelled.
SENSORS = {
    "vlp16": {"elevations": np.linspace(-15.0, 15.0, 16), "azimuth_step": 0.2, "max_range": 100.0},
    "hdl32": {"elevations": np.linspace(-30.67, 10.67, 32), "azimuth_step": 0.16, "max_range": 70.0},
}


def street_scene(seed: int = 0) -> dict:
    """A street along x: a row of buildings each side (with gaps), a cross wall at each end, poles and parked cars.

    Boxes are (centre x, centre y, yaw in radians, half length, half width, height); cylinders (x, y, radius,
    height).  The gaps, poles and cars keep the motion along the street observable (walls alone would not).
    """
    rng = np.random.default_rng(seed)
    boxes, cylinders = [], []
    for side in (-1.0, 1.0):
        x = -60.0
        while x < 60.0:
            length = rng.uniform(8.0, 20.0)
            boxes.append((x + length / 2, side * rng.uniform(10.0, 13.0) + side * 4.0, rng.uniform(-0.05, 0.05),
                          length / 2, 4.0, rng.uniform(6.0, 20.0)))
            x += length + rng.uniform(2.0, 8.0)  # a gap between buildings
        for x in np.arange(-50.0, 50.0, rng.uniform(12.0, 18.0)):
            cylinders.append((x + rng.uniform(-1, 1), side * 6.5, rng.uniform(0.1, 0.2), rng.uniform(4.0, 8.0)))
        for _ in range(4):  # parked cars
            boxes.append((rng.uniform(-40, 40), side * 4.5, rng.uniform(-0.1, 0.1), 2.2, 0.9, 1.5))
    for x in (-70.0, 70.0):  # the street ends at a wall
        boxes.append((x, 0.0, 0.0, 0.5, 30.0, 8.0))
    return {"boxes": np.array(boxes), "cylinders": np.array(cylinders)}


def _hit_boxes(origin, directions, boxes, best):
    for cx, cy, yaw, hx, hy, height in boxes:
        c, s = np.cos(yaw), np.sin(yaw)
        turn = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])  # world -> box frame
        o = turn @ (origin - np.array([cx, cy, height / 2]))
        d = directions @ turn.T
        half = np.array([hx, hy, height / 2])
        with np.errstate(divide="ignore", invalid="ignore"):  # rays parallel to a face: +-inf slabs
            t1, t2 = (-half - o) / d, (half - o) / d
        near = np.nanmax(np.minimum(t1, t2), axis=1)
        far = np.nanmin(np.maximum(t1, t2), axis=1)
        hit = (near <= far) & (near > 0)
        best[hit] = np.minimum(best[hit], near[hit])


def _hit_cylinders(origin, directions, cylinders, best):
    for cx, cy, radius, height in cylinders:
        ox, oy = origin[0] - cx, origin[1] - cy
        a = directions[:, 0] ** 2 + directions[:, 1] ** 2
        b = 2 * (directions[:, 0] * ox + directions[:, 1] * oy)
        disc = b * b - 4 * a * (ox * ox + oy * oy - radius * radius)
        with np.errstate(invalid="ignore", divide="ignore"):
            t = (-b - np.sqrt(disc)) / (2 * a)  # the nearer root: where the ray enters the side
        z = origin[2] + t * directions[:, 2]
        hit = (disc >= 0) & (t > 0) & (z >= 0) & (z <= height)
        best[hit] = np.minimum(best[hit], t[hit])


def scan(pose: regpipe.RigidTransform, scene: dict, sensor: str = "vlp16", range_noise: float = 0.01,
         height: float = 1.8, min_range: float = 1.0, seed: int = 0) -> np.ndarray:
    """One 360-degree sweep from ``pose`` (the sensor's base on the ground, in the world frame): N x 3 points in the
    sensor frame (origin at the optical centre, ``height`` above the base; x forward, z up)."""
    spec = SENSORS[sensor]
    elevation = np.deg2rad(spec["elevations"])[:, None]
    azimuth = np.deg2rad(np.arange(0.0, 360.0, spec["azimuth_step"]))[None, :]
    local = np.stack([np.cos(elevation) * np.cos(azimuth), np.cos(elevation) * np.sin(azimuth),
                      np.sin(elevation) * np.ones_like(azimuth)], axis=-1).reshape(-1, 3)
    mount = pose @ regpipe.RigidTransform.from_rotvec([0.0, 0.0, 0.0], [0.0, 0.0, height])
    origin, directions = mount.translation, local @ mount.rotation.T
    best = np.full(len(directions), np.inf)
    with np.errstate(divide="ignore", invalid="ignore"):
        ground = np.where(directions[:, 2] < 0, -origin[2] / directions[:, 2], np.inf)
    best = np.minimum(best, ground)
    _hit_boxes(origin, directions, scene["boxes"], best)
    _hit_cylinders(origin, directions, scene["cylinders"], best)
    keep = (best >= min_range) & (best <= spec["max_range"])
    ranges = best[keep]
    if range_noise:
        ranges = ranges + np.random.default_rng(seed).normal(0.0, range_noise, len(ranges))
    return local[keep] * ranges[:, None]


def pair(seed: int = 0, forward: float = 1.5, yaw_deg: float = 4.0, sensor: str = "vlp16", range_noise: float = 0.01):
    """(source, target, truth): scans from pose B (``forward`` metres ahead of A, turned ``yaw_deg``) and from pose
    A, each a regpipe.PointCloud in its own sensor frame, and the transform mapping source into target frame."""
    scene = street_scene(seed)
    a = regpipe.RigidTransform.from_rotvec([0.0, 0.0, np.deg2rad(10.0)], [-5.0, 0.3, 0.0])
    b = a @ regpipe.RigidTransform.from_rotvec([0.0, 0.0, np.deg2rad(yaw_deg)], [forward, 0.0, 0.0])
    mount = regpipe.RigidTransform.from_rotvec([0.0, 0.0, 0.0], [0.0, 0.0, 1.8])
    truth = (a @ mount).inverse() @ (b @ mount)  # sensor frame B -> world -> sensor frame A
    source = regpipe.PointCloud(scan(b, scene, sensor, range_noise, seed=seed + 1))
    target = regpipe.PointCloud(scan(a, scene, sensor, range_noise, seed=seed + 2))
    return source, target, truth


def voxelised(source: regpipe.PointCloud, target: regpipe.PointCloud, size: float = 0.25):
    """Both clouds thinned by regpipe's voxel sampler (one point per occupied voxel of ``size`` metres)."""
    sampler = regpipe.create("sampler", f"voxel(size={size!r})")
    rng = np.random.default_rng(0)
    return sampler.sample(source, rng), sampler.sample(target, rng)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sensor", choices=sorted(SENSORS), default="vlp16")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    source, target, truth = pair(args.seed, sensor=args.sensor)
    small = voxelised(source, target)
    ranges = np.linalg.norm(target.points, axis=1)
    print(f"{args.sensor}: source {len(source)} points, target {len(target)} (voxelised {len(small[0])} / "
          f"{len(small[1])}); target ranges {ranges.min():.1f}-{ranges.max():.1f} m, median {np.median(ranges):.1f}; "
          f"truth {truth.angle_deg:.2f} deg, {np.linalg.norm(truth.translation):.2f} m")


if __name__ == "__main__":
    main()
