"""CSCRCTR: constant speed-change rate and constant turn rate.

From the last three points: the step length changes by a constant amount per step (|p7 - p6| - |p6 - p5|) and
the heading by a constant turn rate (the wrapped heading change between the last two displacements). Step
lengths are clipped at zero (an agent that slows down stops, it does not walk backwards). Sample k starts from
the heading rotated by -theta_k, theta_k ~ N(0, 25 degrees) (as in CVM-S).
"""

import numpy as np


def predict_trajectory(trajectory: np.ndarray) -> np.ndarray:
    d_prev = trajectory[:, -2] - trajectory[:, -3]
    d_last = trajectory[:, -1] - trajectory[:, -2]
    len_prev = np.hypot(d_prev[:, 0], d_prev[:, 1])
    len_last = np.hypot(d_last[:, 0], d_last[:, 1])
    heading = np.arctan2(d_last[:, 1], d_last[:, 0])
    turn = np.arctan2(d_prev[:, 0] * d_last[:, 1] - d_prev[:, 1] * d_last[:, 0], (d_prev * d_last).sum(-1))
    turn = np.where(len_prev * len_last > 1e-9, turn, 0.0)
    steps = np.arange(1, 13, dtype=np.float64)[:, None]  # [12, 1]
    lengths = np.maximum(len_last[None, :] + (len_last - len_prev)[None, :] * steps, 0.0)  # [12, N]
    samples = []
    for _ in range(20):
        theta = np.deg2rad(np.random.normal(0, 25))
        angles = (heading - theta)[None, :] + turn[None, :] * steps
        moves = np.stack([np.cos(angles), np.sin(angles)], axis=-1) * lengths[..., None]
        samples.append(trajectory[:, -1][None] + np.cumsum(moves, axis=0))
    return np.stack(samples).transpose(0, 2, 1, 3).astype(np.float32)
