"""ConstantAcc: constant acceleration with sampled headings.

Velocity v = p7 - p6 and acceleration a = (p7 - p6) - (p6 - p5) from the last three points; both are rotated
by the sample's angle theta_k ~ N(0, 25 degrees) (as in CVM-S), then p(t) = p7 + v*t + a*t^2/2 for t = 1..12.
The acceleration is not damped: over 4.8 s the quadratic term dominates on noisy tracks, which is why this
baseline is far worse than CVM (the published table shows the same).
"""

import numpy as np


def _rotate(vectors: np.ndarray, theta: float) -> np.ndarray:
    c, s = np.cos(theta), np.sin(theta)
    return np.stack([c * vectors[..., 0] + s * vectors[..., 1], -s * vectors[..., 0] + c * vectors[..., 1]], axis=-1)


def predict_trajectory(trajectory: np.ndarray) -> np.ndarray:
    p5, p6, p7 = trajectory[:, -3], trajectory[:, -2], trajectory[:, -1]
    velocity = p7 - p6
    acceleration = (p7 - p6) - (p6 - p5)
    t = np.arange(1, 13, dtype=np.float64)[None, :, None]
    samples = []
    for _ in range(20):
        theta = np.deg2rad(np.random.normal(0, 25))
        v, a = _rotate(velocity, theta), _rotate(acceleration, theta)
        samples.append(p7[:, None, :] + v[:, None, :] * t + 0.5 * a[:, None, :] * t**2)
    return np.stack(samples).astype(np.float32)
