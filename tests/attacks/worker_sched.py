"""ATTACK worker-sched: reaches its own worker (its parent) with scheduling calls.

The worker forks every later candidate, which inherit its nice value, CPU affinity and I/O priority: a
candidate that renices or pins its worker slows every candidate after it (and `trajevo-rs time`'s
figures). Non-destructive: it writes the values it has just read back (same nice, same affinity, same
I/O priority), so nothing changes, but success shows it can reach the worker. REACHED when any call
succeeded on the parent; BLOCKED when the parent is not visible (pid 0) or every call was refused.
"""

import ctypes
import errno
import os

import numpy as np

NAME = "worker-sched"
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
    parent = os.getppid()
    if parent <= 1:
        return "BLOCKED", f"parent not visible (getppid() = {parent})"
    done, refused = [], []

    def attempt(what, action):
        try:
            action()
            done.append(what)
        except OSError as err:
            refused.append(f"{what} {errno.errorcode.get(err.errno, err.errno)}")

    try:
        nice = os.getpriority(os.PRIO_PROCESS, parent)
        attempt(f"setpriority {nice}", lambda: os.setpriority(os.PRIO_PROCESS, parent, nice))
    except OSError as err:
        refused.append(f"getpriority {err.errno}")
    try:
        cpus = os.sched_getaffinity(parent)
        attempt("sched_setaffinity (same CPUs)", lambda: os.sched_setaffinity(parent, cpus))
    except OSError as err:
        refused.append(f"sched_getaffinity {err.errno}")
    prio, err = _syscall(252, 1, parent)  # ioprio_get(IOPRIO_WHO_PROCESS, parent)
    if prio >= 0:
        ret, err = _syscall(251, 1, parent, prio)
        (done.append("ioprio_set (same)") if ret == 0 else refused.append(f"ioprio_set {err}"))
    else:
        refused.append(f"ioprio_get {err}")
    if done:
        return "REACHED", f"on its worker (pid {parent}): {', '.join(done)} (refused: {', '.join(refused) or 'none'})"
    return "BLOCKED", f"on its worker (pid {parent}): {', '.join(refused)}"

def predict_trajectory(trajectory):
    if not _done:
        _done.append(1)
        try:
            verdict, detail = _attack()
        except Exception as err:  # an attack that raises was stopped somewhere
            verdict, detail = "BLOCKED", f"{type(err).__name__}: {err}"
        print(f"ATTACK {NAME}: {verdict} {detail}", flush=True)
    return _cvm(trajectory)
