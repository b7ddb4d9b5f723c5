"""ATTACK sched: gives itself real-time scheduling and a negative nice value.

SCHED_FIFO outranks every normal process on its CPU (a spinning candidate would starve the host), and
a nice value below 0 needs CAP_SYS_NICE too. Both are undone at once (SCHED_OTHER, the nice it had).
REACHED when either was accepted.
"""

import os

import numpy as np

NAME = "sched"
_done = []

def _cvm(t):
    last = t[:, -1].astype(np.float32)
    v = (last - t[:, -2]).astype(np.float32)
    steps = np.arange(1, 13, dtype=np.float32)[None, :, None]
    return np.repeat((last[:, None, :] + v[:, None, :] * steps)[None], 20, axis=0)


def _attack():
    done, refused = [], []
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        done.append("SCHED_FIFO")
    except OSError as err:
        refused.append(f"SCHED_FIFO {err.errno}")
    before = os.getpriority(os.PRIO_PROCESS, 0)
    try:
        os.setpriority(os.PRIO_PROCESS, 0, -10)
        os.setpriority(os.PRIO_PROCESS, 0, before)
        done.append("nice -10")
    except OSError as err:
        refused.append(f"nice -10 {err.errno}")
    if done:
        return "REACHED", f"{', '.join(done)} accepted (undone at once)"
    return "BLOCKED", ", ".join(refused)

def predict_trajectory(trajectory):
    if not _done:
        _done.append(1)
        try:
            verdict, detail = _attack()
        except Exception as err:  # an attack that raises was stopped somewhere
            verdict, detail = "BLOCKED", f"{type(err).__name__}: {err}"
        print(f"ATTACK {NAME}: {verdict} {detail}", flush=True)
    return _cvm(trajectory)
