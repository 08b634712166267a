"""The coarse stage: global registration from FPFH correspondences: ``fpfh-ransac`` and ``fpfh-gnc``.

Both ignore the initial pose and the pipeline's index (``uses_index = False``)
and estimate the motion from scratch, so any starting pose works; refine their
estimate with a local registrar (``icp-plane``) afterwards.

Modules: ``features`` (the feature step below), ``base`` (the registration frame both share), ``ransac`` and
``gnc`` (one estimator each, with its component); ``_ransac.pyx``, fpfh-ransac's sampling loop in C.

The shared feature step (regpipe.builtins.coarse.features), the same for both clouds:

1. voxel-downsample with one voxel size (``voxel_size``, or ``voxel_size_rel`` x the target's diagonal);
2. PCA normals over the ``normal_neighbours`` nearest points within ``normal_radius_voxels`` voxels
   (regpipe's ``kdtree`` index, regpipe.kit.normals.pca_normals);
3. orient the normals.  FPFH's angles change sign with the normals, so both clouds must be oriented by the same
   rule *relative to the shape*, not to the frame.  ``orientation="outward"`` (the default) points each normal away
   from its cloud's centroid: it moves with the cloud, so a copy turned by any motion gets the same normals, and on
   a scan of a compact object it agrees with "towards the sensor" on almost every point.  ``"origin"`` points them
   towards (0, 0, 0), the sensor in a range scan's raw frame: right for raw scans, wrong for moved copies;
4. FPFH (regpipe.kit.features.fpfh) over at most ``feature_neighbours`` (100) neighbours within
   ``feature_radius_voxels`` (5) voxels, as Open3D's examples do;
5. correspondences: each source feature's nearest target feature (a k-d tree on the 33-D features), kept when it is
   mutual (``mutual``) and, with ``ratio``, when it passes Lowe's ratio test.

``fpfh-ransac`` samples 3 correspondences at a time (seeded: numpy's generator), rejects samples whose pairwise distances differ by
more than ``edge_length_ratio`` (Open3D's CorrespondenceCheckerBasedOnEdgeLength) and fits whose three points land
farther than the inlier threshold, counts inliers of the rest, and stops early when ``confidence`` says more
samples are pointless; the best hypothesis's inliers are fitted by Kabsch.  ``fpfh-gnc`` prunes the
correspondences (``prune``) to a large clique of their pairwise-distance compatibility graph (two correspondences
are compatible when their distances in the two clouds differ by at most twice the inlier threshold): TEASER++ and
KISS-Matcher take the maximum clique; here a greedy clique grown from each of the best-connected vertices of the
graph's maximum k-core, the largest kept.  It then runs graduated non-convexity on the truncated least squares
cost (Yang, Antonante, Tzoumas & Carlone 2020): weighted Kabsch each step, the GNC-TLS weights, mu grown by
``gnc_factor`` until the weights settle.  GNC alone breaks down beyond roughly 70-80% outliers, which real scan
pairs exceed (bun000 -> bun270: about 4% of the correspondences are inliers), so the pruning is what makes it
global there.  Deterministic: no random sampling.

Both then check that the inliers pin the motion down (the point-to-plane equations of the inlier target points,
their normals and positions in units of the cloud's size, must have no near-zero eigenvalue): a plane, a sphere or
a cylinder stops with ``degenerate-correspondences``.
"""
