"""LinReg: least-squares line through the observed points (8 on ETH-UCY), per agent and coordinate.

x(t) = a + b*t fitted on t = 0..7 and extrapolated to t = 8..19 (on ETH-UCY). Deterministic: the 20 samples are identical.
"""

import numpy as np

# Predicted steps: the evaluator's runner defines PRED_LEN before this module runs (12 on ETH-UCY,
# a custom dataset's own length); 12 when the module is imported on its own.
PRED_LEN = globals().get("PRED_LEN", 12)


def predict_trajectory(trajectory: np.ndarray) -> np.ndarray:
    n, obs = trajectory.shape[:2]
    t = np.arange(obs, dtype=np.float64)
    design = np.stack([np.ones_like(t), t], axis=1)  # [obs, 2]
    targets = trajectory.astype(np.float64).transpose(1, 0, 2).reshape(obs, n * 2)  # [obs, N*2]
    coef, *_ = np.linalg.lstsq(design, targets, rcond=None)  # [2, N*2]
    future_t = np.arange(obs, obs + PRED_LEN, dtype=np.float64)
    future = (coef[0][None, :] + future_t[:, None] * coef[1][None, :]).reshape(PRED_LEN, n, 2).transpose(1, 0, 2)
    return np.repeat(future[None], 20, axis=0).astype(np.float32)
