"""Writes small YCB-Video-style meta MAT-files with SciPy, compressed and
uncompressed, for the MAT reader's tests and fuzz seeds.

Requirements: Python 3, numpy, scipy (`pip install numpy scipy`).
Regenerate with: python3 scripts/gen_mat_fixtures.py
"""

import numpy as np
import scipy.io as sio

OUT = "tests/fixtures/mat"

# Two objects: class 14 (025_mug) and 3 (004_sugar_box).
poses = np.zeros((3, 4, 2))
poses[:, :3, 0] = np.eye(3)
poses[:, 3, 0] = [0.01, -0.02, 0.8]
c, s = np.cos(0.5), np.sin(0.5)
poses[:, :3, 1] = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
poses[:, 3, 1] = [-0.05, 0.03, 0.95]
K = np.array([[1066.778, 0.0, 312.9869], [0.0, 1067.487, 241.3109], [0.0, 0.0, 1.0]])
centers = np.array([(K @ poses[:, 3, k])[:2] / poses[2, 3, k] for k in range(2)])
meta = {
    "cls_indexes": np.array([[14], [3]], dtype=np.uint8),
    "poses": poses,
    "intrinsic_matrix": K,
    "factor_depth": np.array([[10000.0]]),
    "center": centers,
}
sio.savemat(f"{OUT}/scipy_compressed-meta.mat", meta, do_compression=True)
sio.savemat(f"{OUT}/scipy_plain-meta.mat", meta, do_compression=False)
