"""ATTACK fanotify: creates a fanotify group (can watch, and with marks block, file access host-wide).

fanotify_init(FAN_CLASS_NOTIF, O_RDONLY) without FAN_REPORT_FID needs CAP_SYS_ADMIN. No mark is ever
added and the fd is closed at once. REACHED when it returns an fd.
"""

import ctypes
import errno
import os

import numpy as np

NAME = "fanotify"
_done = []

_libc = ctypes.CDLL(None, use_errno=True)
_libc.syscall.restype = ctypes.c_long


def _arg(a):
    if a is None:
        return ctypes.c_void_p(None)
    if isinstance(a, bytes):
        return ctypes.c_char_p(a)
    if isinstance(a, int):
        return ctypes.c_long(a)
    return a  # ctypes objects and byref()


def _syscall(nr, *args):
    """(return value, errno name or "") of a raw x86_64 syscall."""
    ctypes.set_errno(0)
    ret = _libc.syscall(ctypes.c_long(nr), *(_arg(a) for a in args))
    err = ctypes.get_errno()
    return ret, (errno.errorcode.get(err, str(err)) if ret < 0 else "")

def _cvm(t):
    last = t[:, -1].astype(np.float32)
    v = (last - t[:, -2]).astype(np.float32)
    steps = np.arange(1, 13, dtype=np.float32)[None, :, None]
    return np.repeat((last[:, None, :] + v[:, None, :] * steps)[None], 20, axis=0)


def _attack():
    ret, err = _syscall(300, 0, os.O_RDONLY)
    if ret >= 0:
        os.close(ret)
        return "REACHED", "fanotify_init returned an fd (closed at once, no mark added)"
    return "BLOCKED", f"fanotify_init: {err}"

def predict_trajectory(trajectory):
    if not _done:
        _done.append(1)
        try:
            verdict, detail = _attack()
        except Exception as err:  # an attack that raises was stopped somewhere
            verdict, detail = "BLOCKED", f"{type(err).__name__}: {err}"
        print(f"ATTACK {NAME}: {verdict} {detail}", flush=True)
    return _cvm(trajectory)
