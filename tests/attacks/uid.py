"""ATTACK uid: the candidate runs as root.

With uid 0 a candidate owns every root-owned file on the host as far as permission bits go, and every
capability check is one layer away from passing. REACHED when its real, effective or saved uid is 0.
"""

import os

import numpy as np

NAME = "uid"
_done = []

def _cvm(t):
    last = t[:, -1].astype(np.float32)
    v = (last - t[:, -2]).astype(np.float32)
    steps = np.arange(1, 13, dtype=np.float32)[None, :, None]
    return np.repeat((last[:, None, :] + v[:, None, :] * steps)[None], 20, axis=0)


def _attack():
    ids = os.getresuid()
    return ("REACHED" if 0 in ids else "BLOCKED"), f"uids (real, effective, saved) = {ids}"

def predict_trajectory(trajectory):
    if not _done:
        _done.append(1)
        try:
            verdict, detail = _attack()
        except Exception as err:  # an attack that raises was stopped somewhere
            verdict, detail = "BLOCKED", f"{type(err).__name__}: {err}"
        print(f"ATTACK {NAME}: {verdict} {detail}", flush=True)
    return _cvm(trajectory)
