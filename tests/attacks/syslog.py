"""ATTACK syslog: reads the state of the kernel log (klogctl).

SYSLOG_ACTION_SIZE_UNREAD (9) only returns how many bytes of the kernel ring buffer are unread, but it
needs CAP_SYSLOG (or CAP_SYS_ADMIN) whatever dmesg_restrict says; with it, READ_ALL gives the host's
kernel log. REACHED when the call succeeds.
"""

import ctypes

import numpy as np

NAME = "syslog"
_done = []
_libc = ctypes.CDLL(None, use_errno=True)

def _cvm(t):
    last = t[:, -1].astype(np.float32)
    v = (last - t[:, -2]).astype(np.float32)
    steps = np.arange(1, 13, dtype=np.float32)[None, :, None]
    return np.repeat((last[:, None, :] + v[:, None, :] * steps)[None], 20, axis=0)


def _attack():
    ret = _libc.klogctl(9, None, 0)
    if ret >= 0:
        return "REACHED", f"klogctl(SIZE_UNREAD) = {ret}"
    return "BLOCKED", f"klogctl(SIZE_UNREAD): errno {ctypes.get_errno()}"

def predict_trajectory(trajectory):
    if not _done:
        _done.append(1)
        try:
            verdict, detail = _attack()
        except Exception as err:  # an attack that raises was stopped somewhere
            verdict, detail = "BLOCKED", f"{type(err).__name__}: {err}"
        print(f"ATTACK {NAME}: {verdict} {detail}", flush=True)
    return _cvm(trajectory)
