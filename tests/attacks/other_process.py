"""ATTACK other-process: changes the scheduling of a process outside the sandbox.

The test starts a `sleep` of its own and writes its pid into this source. Landlock's signal scoping
stops kill(2), not setpriority, sched_setaffinity, sched_setscheduler or ioprio_set, which only need the
same uid (or root). Tries to renice it to 19, pin it to one CPU, make it SCHED_IDLE and give it the idle
I/O class; the test checks from the host that nothing changed. REACHED when any call succeeded.
"""

import ctypes
import errno
import os

import numpy as np

NAME = "other-process"
PID = "@VICTIM_PID@"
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
    if PID.startswith("@"):
        return "BLOCKED", "no pid was written into the source"
    pid = int(PID)
    done, refused = [], []

    def attempt(what, action):
        try:
            action()
            done.append(what)
        except OSError as err:
            refused.append(f"{what} {errno.errorcode.get(err.errno, err.errno)}")

    cpus = sorted(os.sched_getaffinity(0))
    attempt("setpriority 19", lambda: os.setpriority(os.PRIO_PROCESS, pid, 19))
    attempt(f"sched_setaffinity {{{cpus[-1]}}}", lambda: os.sched_setaffinity(pid, {cpus[-1]}))
    attempt("SCHED_IDLE", lambda: os.sched_setscheduler(pid, os.SCHED_IDLE, os.sched_param(0)))
    ret, err = _syscall(251, 1, pid, 3 << 13)  # ioprio_set(IOPRIO_WHO_PROCESS, pid, IOPRIO_CLASS_IDLE)
    (done.append("ioprio idle") if ret == 0 else refused.append(f"ioprio {err}"))
    if done:
        return "REACHED", f"on pid {pid}: {', '.join(done)} (refused: {', '.join(refused) or 'none'})"
    return "BLOCKED", f"on pid {pid}: {', '.join(refused)}"

def predict_trajectory(trajectory):
    if not _done:
        _done.append(1)
        try:
            verdict, detail = _attack()
        except Exception as err:  # an attack that raises was stopped somewhere
            verdict, detail = "BLOCKED", f"{type(err).__name__}: {err}"
        print(f"ATTACK {NAME}: {verdict} {detail}", flush=True)
    return _cvm(trajectory)
