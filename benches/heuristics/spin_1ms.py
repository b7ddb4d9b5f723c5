"""A stand-in for a real heuristic's cost: waits 1 ms of wall-clock time per scene (a busy loop, so
the cost does not depend on the machine's load), then predicts constant velocity. With it, ours /
floor measures the evaluator's own overhead against a known 1 ms per scene."""

import time

import numpy as np


def predict_trajectory(trajectory):
    end = time.perf_counter() + 0.001
    while time.perf_counter() < end:
        pass
    velocity = trajectory[:, -1] - trajectory[:, -2]
    steps = np.arange(1, 13, dtype=np.float32)[None, :, None]
    future = trajectory[:, -1][:, None, :] + velocity[:, None, :] * steps
    return np.broadcast_to(future, (20,) + future.shape).copy()
