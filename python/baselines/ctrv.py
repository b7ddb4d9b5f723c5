"""CTRV: constant turn rate and velocity.

From the last three points: speed |p7 - p6|, heading of p7 - p6, and turn rate = the wrapped change of heading
between (p6 - p5) and (p7 - p6). Each future step turns by the turn rate and advances by the speed. Sample k
starts from the heading rotated by -theta_k, theta_k ~ N(0, 25 degrees) (as in CVM-S).
"""

import numpy as np


def predict_trajectory(trajectory: np.ndarray) -> np.ndarray:
    d_prev = trajectory[:, -2] - trajectory[:, -3]
    d_last = trajectory[:, -1] - trajectory[:, -2]
    speed = np.hypot(d_last[:, 0], d_last[:, 1])
    heading = np.arctan2(d_last[:, 1], d_last[:, 0])
    turn = np.arctan2(d_prev[:, 0] * d_last[:, 1] - d_prev[:, 1] * d_last[:, 0], (d_prev * d_last).sum(-1))
    # A stationary agent has no heading change to speak of.
    turn = np.where(np.hypot(d_prev[:, 0], d_prev[:, 1]) * speed > 1e-9, turn, 0.0)
    steps = np.arange(1, 13, dtype=np.float64)[:, None]  # [12, 1]
    samples = []
    for _ in range(20):
        theta = np.deg2rad(np.random.normal(0, 25))
        angles = (heading - theta)[None, :] + turn[None, :] * steps  # [12, N]
        moves = np.stack([np.cos(angles), np.sin(angles)], axis=-1) * speed[None, :, None]  # [12, N, 2]
        samples.append(trajectory[:, -1][None] + np.cumsum(moves, axis=0))
    return np.stack(samples).transpose(0, 2, 1, 3).astype(np.float32)
