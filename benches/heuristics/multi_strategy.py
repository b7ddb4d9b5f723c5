"""A heavier heuristic for the benchmarks: it loops over agents in Python and builds each agent's 20
hypotheses from three strategies (scaled last velocity, a fan of headings around the averaged velocity,
a damped averaged velocity), the way LLM-written heuristics often do."""

import numpy as np


def predict_trajectory(trajectory: np.ndarray) -> np.ndarray:
    n = trajectory.shape[0]
    out = np.empty((20, n, 12, 2), dtype=np.float32)
    steps = np.arange(1, 13, dtype=np.float64)
    for i in range(n):
        track = trajectory[i].astype(np.float64)
        v_last = track[-1] - track[-2]
        v_avg = (track[-1] - track[-4]) / 3.0
        speed = float(np.hypot(v_avg[0], v_avg[1]))
        heading = float(np.arctan2(v_avg[1], v_avg[0]))
        for k in range(20):
            if k < 5:
                v = v_last * (0.8 + 0.1 * k)
            elif k < 15:
                angle = heading + np.deg2rad((k - 10) * 4.0)
                v = speed * np.array([np.cos(angle), np.sin(angle)])
            else:
                v = v_avg * (1.0 - 0.05 * (k - 15))
            out[k, i] = track[-1] + np.outer(steps, v)
    return out
