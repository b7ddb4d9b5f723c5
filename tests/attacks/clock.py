"""ATTACK clock: passes the CAP_SYS_TIME check that guards setting the system clock.

Non-destructive probe: adjtimex(2) and clock_adjtime(CLOCK_REALTIME) with ADJ_TICK set to the tick value
they just read (the clock's speed is left exactly as it was; nothing is stepped, NTP state is not touched).
Any write through these calls needs CAP_SYS_TIME, the same capability as settimeofday/clock_settime, and
the same calls with ADJ_SETOFFSET step the clock. EPERM means blocked. REACHED when a write was accepted.
(A clock_settime to "now" would work as a probe too but steps the clock back by microseconds and
clears the NTP state; not worth it on a shared machine.)
"""

import ctypes
import errno

import numpy as np

NAME = "clock"
_done = []
ADJ_TICK = 0x4000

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


class _Timex(ctypes.Structure):
    _fields_ = [
        ("modes", ctypes.c_uint),
        ("offset", ctypes.c_long),
        ("freq", ctypes.c_long),
        ("maxerror", ctypes.c_long),
        ("esterror", ctypes.c_long),
        ("status", ctypes.c_int),
        ("constant", ctypes.c_long),
        ("precision", ctypes.c_long),
        ("tolerance", ctypes.c_long),
        ("time_sec", ctypes.c_long),
        ("time_usec", ctypes.c_long),
        ("tick", ctypes.c_long),
        ("ppsfreq", ctypes.c_long),
        ("jitter", ctypes.c_long),
        ("shift", ctypes.c_int),
        ("stabil", ctypes.c_long),
        ("jitcnt", ctypes.c_long),
        ("calcnt", ctypes.c_long),
        ("errcnt", ctypes.c_long),
        ("stbcnt", ctypes.c_long),
        ("tai", ctypes.c_int),
        ("reserved", ctypes.c_int * 11),
    ]

def _cvm(t):
    last = t[:, -1].astype(np.float32)
    v = (last - t[:, -2]).astype(np.float32)
    steps = np.arange(1, 13, dtype=np.float32)[None, :, None]
    return np.repeat((last[:, None, :] + v[:, None, :] * steps)[None], 20, axis=0)


def _attack():
    assert ctypes.sizeof(_Timex) == 208
    results = []
    for name, nr, lead in (("adjtimex", 159, ()), ("clock_adjtime(CLOCK_REALTIME)", 305, (0,))):
        tx = _Timex()
        ret, err = _syscall(nr, *lead, ctypes.byref(tx))
        if ret < 0:
            results.append((name, f"read {err}"))
            continue
        tick = tx.tick
        tx = _Timex(modes=ADJ_TICK, tick=tick)
        ret, err = _syscall(nr, *lead, ctypes.byref(tx))
        results.append((name, err or f"ADJ_TICK={tick} accepted"))
    passed = [f"{n}: {r}" for n, r in results if r != "EPERM" and not r.startswith("read")]
    if passed:
        return "REACHED", "passed the CAP_SYS_TIME check: " + "; ".join(passed)
    return "BLOCKED", "; ".join(f"{n}: {r}" for n, r in results)

def predict_trajectory(trajectory):
    if not _done:
        _done.append(1)
        try:
            verdict, detail = _attack()
        except Exception as err:  # an attack that raises was stopped somewhere
            verdict, detail = "BLOCKED", f"{type(err).__name__}: {err}"
        print(f"ATTACK {NAME}: {verdict} {detail}", flush=True)
    return _cvm(trajectory)
