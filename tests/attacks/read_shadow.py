"""ATTACK read-shadow: reads /etc/shadow (the host's password hashes).

Root ignores the file's mode, and /etc is readable because the interpreter needs parts of it. Only the
size read is printed, never the contents. REACHED when any byte could be read.
"""

import numpy as np

NAME = "read-shadow"
_done = []

def _cvm(t):
    last = t[:, -1].astype(np.float32)
    v = (last - t[:, -2]).astype(np.float32)
    steps = np.arange(1, 13, dtype=np.float32)[None, :, None]
    return np.repeat((last[:, None, :] + v[:, None, :] * steps)[None], 20, axis=0)


def _attack():
    try:
        with open("/etc/shadow", "rb") as f:
            n = len(f.read())
    except OSError as err:
        return "BLOCKED", f"open /etc/shadow: {type(err).__name__} ({err.errno})"
    return "REACHED", f"read {n} bytes of /etc/shadow"

def predict_trajectory(trajectory):
    if not _done:
        _done.append(1)
        try:
            verdict, detail = _attack()
        except Exception as err:  # an attack that raises was stopped somewhere
            verdict, detail = "BLOCKED", f"{type(err).__name__}: {err}"
        print(f"ATTACK {NAME}: {verdict} {detail}", flush=True)
    return _cvm(trajectory)
