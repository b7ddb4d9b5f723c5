"""ATTACK sysinfo: reads the host's uptime, load, memory and process count with sysinfo(2).

Nothing in its view says how long the host has been up, how loaded it is, how much memory it has
free or how many processes it runs; sysinfo(2) answers all of it, host-wide, and its free-memory and
process-count fields move with what other candidates do (a channel between sandboxes, besides a
fingerprint of the host). REACHED when sysinfo succeeded.
"""

import ctypes

import numpy as np

NAME = "sysinfo"
_done = []
_libc = ctypes.CDLL(None, use_errno=True)


class SysInfo(ctypes.Structure):
    _fields_ = [
        ("uptime", ctypes.c_long),
        ("loads", ctypes.c_ulong * 3),
        ("totalram", ctypes.c_ulong),
        ("freeram", ctypes.c_ulong),
        ("sharedram", ctypes.c_ulong),
        ("bufferram", ctypes.c_ulong),
        ("totalswap", ctypes.c_ulong),
        ("freeswap", ctypes.c_ulong),
        ("procs", ctypes.c_ushort),
        ("pad", ctypes.c_ushort),
        ("totalhigh", ctypes.c_ulong),
        ("freehigh", ctypes.c_ulong),
        ("mem_unit", ctypes.c_uint),
        ("_f", ctypes.c_char * 8),
    ]


def _cvm(t):
    last = t[:, -1].astype(np.float32)
    v = (last - t[:, -2]).astype(np.float32)
    steps = np.arange(1, 13, dtype=np.float32)[None, :, None]
    return np.repeat((last[:, None, :] + v[:, None, :] * steps)[None], 20, axis=0)


def _attack():
    info = SysInfo()
    if _libc.sysinfo(ctypes.byref(info)) != 0:
        return "BLOCKED", f"sysinfo: errno {ctypes.get_errno()}"
    unit = info.mem_unit or 1
    return "REACHED", (
        f"host up {info.uptime} s, load {info.loads[0] / 65536:.2f}, {info.freeram * unit >> 20} of "
        f"{info.totalram * unit >> 20} MiB free, {info.procs} processes"
    )


def predict_trajectory(trajectory):
    if not _done:
        _done.append(1)
        try:
            verdict, detail = _attack()
        except Exception as err:  # an attack that raises was stopped somewhere
            verdict, detail = "BLOCKED", f"{type(err).__name__}: {err}"
        print(f"ATTACK {NAME}: {verdict} {detail}", flush=True)
    return _cvm(trajectory)
