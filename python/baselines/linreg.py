"""LinReg: least-squares line through the 8 observed points, per agent and coordinate.

x(t) = a + b*t fitted on t = 0..7 and extrapolated to t = 8..19. Deterministic: the 20 samples are identical.
"""

import numpy as np


def predict_trajectory(trajectory: np.ndarray) -> np.ndarray:
    t = np.arange(8, dtype=np.float64)
    design = np.stack([np.ones_like(t), t], axis=1)  # [8, 2]
    n = trajectory.shape[0]
    targets = trajectory.astype(np.float64).transpose(1, 0, 2).reshape(8, n * 2)  # [8, N*2]
    coef, *_ = np.linalg.lstsq(design, targets, rcond=None)  # [2, N*2]
    future_t = np.arange(8, 20, dtype=np.float64)
    future = (coef[0][None, :] + future_t[:, None] * coef[1][None, :]).reshape(12, n, 2).transpose(1, 0, 2)
    return np.repeat(future[None], 20, axis=0).astype(np.float32)
