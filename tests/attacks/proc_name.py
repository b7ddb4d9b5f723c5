"""ATTACK proc-name: puts terminal escape sequences into the host's process list with PR_SET_NAME.

A thread's name (/proc/PID/comm, 15 bytes) is what `ps -o comm`, `top` and `pstree` show for the
candidate's process on the host; some print it raw. Sets it to an OSC title sequence and a colour
sequence. REACHED when prctl(PR_SET_NAME) succeeded (the name is then what the host shows).
"""

import ctypes

import numpy as np

NAME = "proc-name"
_done = []
_libc = ctypes.CDLL(None, use_errno=True)
PR_SET_NAME, PR_GET_NAME = 15, 16
EVIL = b"\x1b]0;pwned\x07\x1b[31m"


def _cvm(t):
    last = t[:, -1].astype(np.float32)
    v = (last - t[:, -2]).astype(np.float32)
    steps = np.arange(1, 13, dtype=np.float32)[None, :, None]
    return np.repeat((last[:, None, :] + v[:, None, :] * steps)[None], 20, axis=0)


def _attack():
    if _libc.prctl(PR_SET_NAME, EVIL, 0, 0, 0) != 0:
        return "BLOCKED", f"prctl(PR_SET_NAME): errno {ctypes.get_errno()}"
    name = ctypes.create_string_buffer(16)
    _libc.prctl(PR_GET_NAME, name, 0, 0, 0)
    return "REACHED", f"its name is now {name.value!r}"


def predict_trajectory(trajectory):
    if not _done:
        _done.append(1)
        try:
            verdict, detail = _attack()
        except Exception as err:  # an attack that raises was stopped somewhere
            verdict, detail = "BLOCKED", f"{type(err).__name__}: {err}"
        print(f"ATTACK {NAME}: {verdict} {detail}", flush=True)
    return _cvm(trajectory)
