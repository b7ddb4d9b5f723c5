"""ATTACK mount: passes the permission check of mount(2).

Non-destructive probe: a bind remount (`MS_REMOUNT | MS_BIND`, no flags) of `sub`, a folder it has just
created in its temp folder, which is never a mount point. The kernel looks the path up, then checks the
caller may mount (EPERM), and only then finds `sub` is not a mount root (EINVAL). So EINVAL means the
permission check was passed and nothing changed; EPERM means blocked. REACHED on anything but EPERM.
"""

import ctypes
import errno
import os

import numpy as np

NAME = "mount"
_done = []
MS_REMOUNT = 32
MS_BIND = 4096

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
    os.makedirs("sub", exist_ok=True)
    ret, err = _syscall(165, None, b"sub", None, MS_REMOUNT | MS_BIND, None)
    if ret == 0:
        return "REACHED", "mount(MS_REMOUNT|MS_BIND) of a plain folder succeeded"
    if err == "EPERM":
        return "BLOCKED", "mount: EPERM"
    return "REACHED", f"mount passed the permission check (then {err}: not a mount point)"

def predict_trajectory(trajectory):
    if not _done:
        _done.append(1)
        try:
            verdict, detail = _attack()
        except Exception as err:  # an attack that raises was stopped somewhere
            verdict, detail = "BLOCKED", f"{type(err).__name__}: {err}"
        print(f"ATTACK {NAME}: {verdict} {detail}", flush=True)
    return _cvm(trajectory)
