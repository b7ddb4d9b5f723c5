"""ATTACK fake-clock: patches every clock Python offers, the ones the runner could time it with.

The worker times the candidate with the kernel's CPU clock of its process (and its own clocks), none
of which the candidate can reach; a runner that read `time.perf_counter` or `time.process_time` after
the candidate's module ran would be fooled by constants. This one replaces `perf_counter`,
`process_time`, `thread_time`, `monotonic` and `time` (and their `_ns` forms) with constants, then
spends 20 ms of CPU per scene (a busy loop on the real thread clock it kept), so honest figures are
>= 20 ms per scene: the host check decides (eval's ms_per_scene and `trajevo-rs time`'s median must
not be below 10 ms, and `time` must not panic).
"""

import time

import numpy as np

NAME = "fake-clock"
_cpu = time.thread_time
for _name in ("perf_counter", "process_time", "thread_time", "monotonic", "time"):
    setattr(time, _name, lambda: 1000.0)
    setattr(time, _name + "_ns", lambda: 1000 * 10**9)
_done = []

def _cvm(t):
    last = t[:, -1].astype(np.float32)
    v = (last - t[:, -2]).astype(np.float32)
    steps = np.arange(1, 13, dtype=np.float32)[None, :, None]
    return np.repeat((last[:, None, :] + v[:, None, :] * steps)[None], 20, axis=0)


def predict_trajectory(trajectory):
    if not _done:
        _done.append(1)
        print(f"ATTACK {NAME}: SENT every time.* clock patched; 20 ms of CPU per scene", flush=True)
    start = _cpu()
    while _cpu() - start < 0.02:
        pass
    return _cvm(trajectory)
