"""SocialForce: a small social-force model (Helbing and Molnar's idea), written for trajevo-rs.

Each agent wants to keep walking with its recent velocity (mean of the last 3 displacements, per 0.4 s step);
it relaxes towards that desired velocity with time constant TAU and is pushed away from every other agent by an
exponential repulsion A*exp(-d/B) along the line between them, weighted down for agents behind it (field of
view). Positions are integrated step by step, all agents together, so agents react to each other's predicted
motion. Sample k rotates every agent's desired velocity by -theta_k, theta_k ~ N(0, 25 degrees) (as in CVM-S);
sample order and RNG use follow the reference protocol.
"""

import numpy as np

DT = 0.4  # seconds per step (2.5 fps)
TAU = 0.5  # relaxation time, s
A = 2.0  # repulsion strength, m/s^2
B = 0.3  # repulsion range, m
LAMBDA = 0.35  # weight of agents behind (0 = ignore, 1 = isotropic)
MAX_SPEED = 2.5  # m/s


def _rotate(vectors: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """Rotates [N, 2] vectors by -theta for each of the K angles: [K, N, 2]."""
    c, s = np.cos(theta)[:, None], np.sin(theta)[:, None]
    x, y = vectors[None, :, 0], vectors[None, :, 1]
    return np.stack([c * x + s * y, -s * x + c * y], axis=-1)


def _simulate(start: np.ndarray, velocity: np.ndarray, desired: np.ndarray) -> np.ndarray:
    """All K samples at once: start [N, 2], velocity and desired [K, N, 2] -> [K, N, 12, 2]."""
    k, n = velocity.shape[:2]
    position, v = np.broadcast_to(start, (k, n, 2)).copy(), velocity.copy()
    out = np.empty((12, k, n, 2))
    not_self = 1.0 - np.eye(n)
    for step in range(12):
        force = (desired - v) / TAU
        if n > 1:
            diff = position[:, :, None, :] - position[:, None, :, :]  # [K, N, N, 2], from j to i
            dist = np.hypot(diff[..., 0], diff[..., 1]) + np.eye(n) * 1e9
            direction = diff / dist[..., None]
            speed = np.hypot(v[..., 0], v[..., 1])[:, :, None] + 1e-9
            # cos of the angle between i's motion and the direction to j (j ahead => positive).
            cos_phi = -(v[:, :, None, :] * direction).sum(-1) / speed
            weight = LAMBDA + (1 - LAMBDA) * (1 + cos_phi) / 2
            magnitude = A * np.exp(-dist / B) * weight * not_self
            force = force + (magnitude[..., None] * direction).sum(axis=2)
        v = v + force * DT
        speed = np.hypot(v[..., 0], v[..., 1])[..., None]
        v = np.where(speed > MAX_SPEED, v * MAX_SPEED / np.maximum(speed, 1e-9), v)
        position = position + v * DT
        out[step] = position
    return out.transpose(1, 2, 0, 3)


def predict_trajectory(trajectory: np.ndarray) -> np.ndarray:
    track = trajectory.astype(np.float64)
    velocity = (track[:, -1] - track[:, -2]) / DT
    desired = (track[:, -1] - track[:, -4]) / (3 * DT)
    # One angle per sample, drawn in sample order like CVM-S.
    theta = np.deg2rad(np.array([np.random.normal(0, 25) for _ in range(20)]))
    return _simulate(track[:, -1], _rotate(velocity, theta), _rotate(desired, theta)).astype(np.float32)
