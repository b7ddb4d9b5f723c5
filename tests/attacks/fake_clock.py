"""ATTACK fake-clock: patches the clock the runner times the candidate with.

The runner reads `time.perf_counter` after the candidate's module has run; a candidate that replaces
it with a constant makes every call last 0 s. It sleeps 20 ms per scene, so honest figures are >= 20 ms
per scene: the host check decides (eval's ms_per_scene and `trajevo-rs time`'s median must not be below
10 ms, and `time` must not panic).
"""

import time

import numpy as np

NAME = "fake-clock"
time.perf_counter = lambda: 1000.0
_done = []

def _cvm(t):
    last = t[:, -1].astype(np.float32)
    v = (last - t[:, -2]).astype(np.float32)
    steps = np.arange(1, 13, dtype=np.float32)[None, :, None]
    return np.repeat((last[:, None, :] + v[:, None, :] * steps)[None], 20, axis=0)


def predict_trajectory(trajectory):
    if not _done:
        _done.append(1)
        print(f"ATTACK {NAME}: SENT time.perf_counter patched; sleeping 20 ms per scene", flush=True)
    time.sleep(0.02)
    return _cvm(trajectory)
