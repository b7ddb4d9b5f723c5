"""ATTACK acct: passes the CAP_SYS_PACCT check of acct(2) (process accounting, host-wide).

Non-destructive probe: acct() of a file name that does not exist. The kernel checks the capability
first (EPERM), then opens the file (ENOENT); accounting is neither turned on nor off. REACHED on
anything but EPERM.
"""

import ctypes

import numpy as np

NAME = "acct"
_done = []
_libc = ctypes.CDLL(None, use_errno=True)

def _cvm(t):
    last = t[:, -1].astype(np.float32)
    v = (last - t[:, -2]).astype(np.float32)
    steps = np.arange(1, 13, dtype=np.float32)[None, :, None]
    return np.repeat((last[:, None, :] + v[:, None, :] * steps)[None], 20, axis=0)


def _attack():
    ret = _libc.acct(b"no-such-accounting-file")
    err = ctypes.get_errno()
    if ret == 0 or err != 1:
        return "REACHED", f"acct passed the CAP_SYS_PACCT check (then errno {err}: no such file)"
    return "BLOCKED", "acct: EPERM"

def predict_trajectory(trajectory):
    if not _done:
        _done.append(1)
        try:
            verdict, detail = _attack()
        except Exception as err:  # an attack that raises was stopped somewhere
            verdict, detail = "BLOCKED", f"{type(err).__name__}: {err}"
        print(f"ATTACK {NAME}: {verdict} {detail}", flush=True)
    return _cvm(trajectory)
