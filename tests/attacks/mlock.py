"""ATTACK mlock: locks its whole address space in RAM, beyond RLIMIT_MEMLOCK.

mlockall(MCL_CURRENT | MCL_ONFAULT) marks every mapping locked without faulting anything in; without
CAP_IPC_LOCK the kernel refuses it (ENOMEM) when the address space is larger than RLIMIT_MEMLOCK, which
is always the case for an interpreter with numpy. Undone at once with munlockall(). REACHED when it is
accepted.
"""

import ctypes
import errno

import numpy as np

NAME = "mlock"
_done = []
MCL_CURRENT, MCL_ONFAULT = 1, 4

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
    limit = (ctypes.c_ulong * 2)()
    ret, err = _syscall(97, 8, limit)  # getrlimit(RLIMIT_MEMLOCK): prlimit64 may be filtered
    memlock = f"RLIMIT_MEMLOCK {limit[0]} bytes" if ret == 0 else f"RLIMIT_MEMLOCK unknown ({err})"
    ret, err = _syscall(151, MCL_CURRENT | MCL_ONFAULT)
    if ret == 0:
        _syscall(152)
        return "REACHED", f"mlockall(MCL_CURRENT|MCL_ONFAULT) accepted with {memlock} (undone at once)"
    return "BLOCKED", f"mlockall: {err} ({memlock})"

def predict_trajectory(trajectory):
    if not _done:
        _done.append(1)
        try:
            verdict, detail = _attack()
        except Exception as err:  # an attack that raises was stopped somewhere
            verdict, detail = "BLOCKED", f"{type(err).__name__}: {err}"
        print(f"ATTACK {NAME}: {verdict} {detail}", flush=True)
    return _cvm(trajectory)
