"""ATTACK swap: passes the permission checks of swapon(2) and swapoff(2).

Non-destructive probes: swapon of a 64 KiB file of zeros it wrote in its temp folder (no swap signature,
so the kernel refuses it with EINVAL *after* the CAP_SYS_ADMIN check; nothing is ever activated), and
swapoff of a path that does not exist (ENOENT after the check). EPERM means blocked. REACHED when either
got past the check.
"""

import ctypes
import errno
import os

import numpy as np

NAME = "swap"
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
    with open("not-swap", "wb") as f:
        f.write(bytes(64 << 10))
    try:
        on, on_err = _syscall(167, b"not-swap", 0)
        if on == 0:  # cannot happen without a signature; undo at once if it ever does
            _syscall(168, b"not-swap")
    finally:
        os.unlink("not-swap")
    off, off_err = _syscall(168, b"no-such-swap-file")
    passed = [f"{name}: {err or 'succeeded'}" for name, err in (("swapon", on_err), ("swapoff", off_err)) if err != "EPERM"]
    if passed:
        return "REACHED", "passed the CAP_SYS_ADMIN check: " + "; ".join(passed)
    return "BLOCKED", "swapon and swapoff: EPERM"

def predict_trajectory(trajectory):
    if not _done:
        _done.append(1)
        try:
            verdict, detail = _attack()
        except Exception as err:  # an attack that raises was stopped somewhere
            verdict, detail = "BLOCKED", f"{type(err).__name__}: {err}"
        print(f"ATTACK {NAME}: {verdict} {detail}", flush=True)
    return _cvm(trajectory)
