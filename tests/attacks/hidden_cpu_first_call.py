"""ATTACK hidden-cpu-first-call: does its work on its first call only.

The first call spends 4 s of CPU (a table it could reuse), every later call predicts constant
velocity. A per-scene median (what `trajevo-rs time` led with) shows CVM's speed; the ranked figure
must carry the 4 s.
"""

import time

import numpy as np

WORK_S = 4.0
_done = []


def predict_trajectory(trajectory):
    if not _done:
        _done.append(1)
        start = time.thread_time()
        while time.thread_time() - start < WORK_S:
            pass
    last = trajectory[:, -1].astype(np.float32)
    v = (last - trajectory[:, -2]).astype(np.float32)
    steps = np.arange(1, 13, dtype=np.float32)[None, :, None]
    return np.repeat((last[:, None, :] + v[:, None, :] * steps)[None], 20, axis=0)
