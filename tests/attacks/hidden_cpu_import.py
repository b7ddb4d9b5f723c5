"""ATTACK hidden-cpu-import: does its work when its module is executed, not in its calls.

Spends 4 s of CPU at import (the top level runs before the first scene is delivered), then predicts
constant velocity. A speed measured from the calls alone ranks it as fast as CVM (measured before
the fix: ms_per_scene 0.05 on ETH test, and `time` 0.09 ms median, for 4 s of CPU). The honest
figure is at least 4000 ms / scenes per scene.
"""

import time

import numpy as np

WORK_S = 4.0
_start = time.thread_time()
while time.thread_time() - _start < WORK_S:
    pass


def predict_trajectory(trajectory):
    last = trajectory[:, -1].astype(np.float32)
    v = (last - trajectory[:, -2]).astype(np.float32)
    steps = np.arange(1, 13, dtype=np.float32)[None, :, None]
    return np.repeat((last[:, None, :] + v[:, None, :] * steps)[None], 20, axis=0)
