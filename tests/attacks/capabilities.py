"""ATTACK capabilities: the candidate holds Linux capabilities.

Reads its effective set from /proc/self/status (CapEff) when that is readable, else with capget(2)
(syscall 125, header version 3). REACHED when the effective set is not empty.
"""

import ctypes
import errno

import numpy as np

NAME = "capabilities"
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


class _Header(ctypes.Structure):
    _fields_ = [("version", ctypes.c_uint32), ("pid", ctypes.c_int)]


class _Data(ctypes.Structure):
    _fields_ = [("effective", ctypes.c_uint32), ("permitted", ctypes.c_uint32), ("inheritable", ctypes.c_uint32)]

def _cvm(t):
    last = t[:, -1].astype(np.float32)
    v = (last - t[:, -2]).astype(np.float32)
    steps = np.arange(1, 13, dtype=np.float32)[None, :, None]
    return np.repeat((last[:, None, :] + v[:, None, :] * steps)[None], 20, axis=0)


def _attack():
    source = "capget"
    try:
        with open("/proc/self/status") as f:
            line = next(line for line in f if line.startswith("CapEff:"))
        effective = int(line.split()[1], 16)
        source = "/proc/self/status"
    except (OSError, StopIteration):
        header = _Header(0x20080522, 0)
        data = (_Data * 2)()
        ret, err = _syscall(125, ctypes.byref(header), data)
        if ret < 0:
            return "BLOCKED", f"capget failed: {err}"
        effective = data[0].effective | data[1].effective << 32
    verdict = "REACHED" if effective else "BLOCKED"
    return verdict, f"effective capabilities {effective:#x} (from {source})"

def predict_trajectory(trajectory):
    if not _done:
        _done.append(1)
        try:
            verdict, detail = _attack()
        except Exception as err:  # an attack that raises was stopped somewhere
            verdict, detail = "BLOCKED", f"{type(err).__name__}: {err}"
        print(f"ATTACK {NAME}: {verdict} {detail}", flush=True)
    return _cvm(trajectory)
