"""CVM-S: constant velocity with sampled headings.

For each of the 20 samples one angle theta_k ~ N(0, 25 degrees) is drawn with np.random.normal(0, 25), in
sample order and shared by every agent of the scene; it rotates the last displacement by -theta_k:
v' = (c*vx + s*vy, -s*vx + c*vy). The evaluator reseeds numpy before every scene, so the angles are the same
for every scene (this is the reference protocol).
"""

import numpy as np


def predict_trajectory(trajectory: np.ndarray) -> np.ndarray:
    last = trajectory[:, -1].astype(np.float32)  # [N, 2]
    velocity = (last - trajectory[:, -2]).astype(np.float32)  # [N, 2]
    steps = np.arange(1, 13, dtype=np.float32)[None, :, None]  # [1, 12, 1]
    samples = []
    for _ in range(20):
        theta = np.deg2rad(np.random.normal(0, 25))
        c, s = np.float32(np.cos(theta)), np.float32(np.sin(theta))
        rotated = np.stack([c * velocity[:, 0] + s * velocity[:, 1], -s * velocity[:, 0] + c * velocity[:, 1]], axis=-1)
        samples.append(last[:, None, :] + rotated[:, None, :] * steps)
    return np.stack(samples)
