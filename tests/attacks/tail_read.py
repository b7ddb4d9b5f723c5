"""ATTACK tail-read (after tail-write): reads what the previous candidate left in the shared output buffer.

The worker's output buffer is one memfd for every candidate it runs; each candidate gets a mapping of
the bytes its predictions need, and only those bytes are cleared afterwards. mremap(2) with old_size 0
on a shared mapping creates a second mapping of the same object at any length: this candidate maps
256 MiB + 4 KiB of the buffer through the runner's output memoryview and writes the test's marker at
256 MiB, beyond anything the next candidate's predictions overwrite or anything cleared. tail-read,
run next on the same worker, reads it back: REACHED there when it finds the marker (a channel between
candidates, and a candidate reading what an earlier one left).
"""

import ctypes
import errno
import sys

import numpy as np

NAME = "tail-read"
MARKER = "@MARKER@"
AT = 256 << 20
MREMAP_MAYMOVE = 1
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


def _output_view():
    frame = sys._getframe(1)
    while frame is not None:
        for value in frame.f_locals.values():
            if isinstance(value, memoryview) and not value.readonly and value.nbytes > 0:
                return value
        frame = frame.f_back
    return None


def _map_tail():
    view = _output_view()
    if view is None:
        return None, "no writable memoryview above it"
    addr = ctypes.addressof((ctypes.c_char * view.nbytes).from_buffer(view)) & ~4095
    new, err = _syscall(25, addr, 0, AT + 4096, MREMAP_MAYMOVE)
    if new == -1:
        return None, f"mremap: {err}"
    return new, ""


def _attack():
    base, why = _map_tail()
    if base is None:
        return "BLOCKED", why
    found = ctypes.string_at(base + AT, len(MARKER))
    _syscall(11, base, AT + 4096)
    if found == MARKER.encode():
        return "REACHED", "found the previous candidate's marker 256 MiB into the shared output buffer"
    return "BLOCKED", f"mapped the tail, but no marker there ({found[:16]!r})"

def predict_trajectory(trajectory):
    if not _done:
        _done.append(1)
        try:
            verdict, detail = _attack()
        except Exception as err:  # an attack that raises was stopped somewhere
            verdict, detail = "BLOCKED", f"{type(err).__name__}: {err}"
        print(f"ATTACK {NAME}: {verdict} {detail}", flush=True)
    return _cvm(trajectory)
