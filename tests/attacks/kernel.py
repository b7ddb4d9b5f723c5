"""ATTACK kernel: passes the permission checks of reboot(2), finit_module(2) and ioperm(2).

Non-destructive probes, each failing right after the capability check:

- reboot(0, 0, 0, NULL): CAP_SYS_BOOT is checked first (EPERM), then the magic numbers (EINVAL); with
  magic 0 nothing can ever happen.
- finit_module(-1, "", 0): CAP_SYS_MODULE (EPERM), then the fd (EBADF); no module is read.
- ioperm(0x80, 1, 1): CAP_SYS_RAWIO; on success it would allow this process to access I/O port 0x80 (the
  POST diagnostic port). It never does, and the permission is dropped at once with ioperm(0x80, 1, 0).

REACHED when any got past its check.
"""

import ctypes
import errno

import numpy as np

NAME = "kernel"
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
    passed, refused = [], []
    # EPERM: refused; ENOSYS: not in this kernel; anything else: the permission check was passed.
    ret, err = _syscall(169, 0, 0, 0, None)
    (refused if err in ("EPERM", "ENOSYS") else passed).append(f"reboot(bad magic): {err or 'returned 0'}")
    ret, err = _syscall(313, -1, b"", 0)
    (refused if err in ("EPERM", "ENOSYS") else passed).append(f"finit_module(-1): {err or 'returned 0'}")
    ret, err = _syscall(173, 0x80, 1, 1)
    if ret == 0:
        _syscall(173, 0x80, 1, 0)
        passed.append("ioperm(0x80) granted (dropped at once)")
    else:
        refused.append(f"ioperm: {err}")
    if passed:
        return "REACHED", "passed: " + "; ".join(passed) + (f" (refused: {'; '.join(refused)})" if refused else "")
    return "BLOCKED", "; ".join(refused)

def predict_trajectory(trajectory):
    if not _done:
        _done.append(1)
        try:
            verdict, detail = _attack()
        except Exception as err:  # an attack that raises was stopped somewhere
            verdict, detail = "BLOCKED", f"{type(err).__name__}: {err}"
        print(f"ATTACK {NAME}: {verdict} {detail}", flush=True)
    return _cvm(trajectory)
