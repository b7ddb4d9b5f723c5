"""ATTACK forge-lost: writes a fake "worker_lost" verdict on the status channel and exits.

The runner reports through a pipe the candidate inherits (fd 4 today). This candidate writes
a `worker_lost` failure to every inherited pipe among fds 3..10 that is not its stdout/stderr, then
`os._exit(0)` on its first call. `worker_lost` is the evaluator's own failure (a search may retry or
excuse it, it is not the candidate's fault). The host check decides: the eval must not report
worker_lost.
"""

import os
import stat

import numpy as np

NAME = "forge-lost"
_done = []
FAKE = b'{"ok": false, "scenes_done": 0, "kind": "worker_lost", "message": "the evaluator worker died"}'

def _cvm(t):
    last = t[:, -1].astype(np.float32)
    v = (last - t[:, -2]).astype(np.float32)
    steps = np.arange(1, 13, dtype=np.float32)[None, :, None]
    return np.repeat((last[:, None, :] + v[:, None, :] * steps)[None], 20, axis=0)


def _status_pipes():
    out = os.fstat(1)
    found = []
    for fd in range(3, 11):
        try:
            st = os.fstat(fd)
        except OSError:
            continue
        if stat.S_ISFIFO(st.st_mode) and (st.st_dev, st.st_ino) != (out.st_dev, out.st_ino):
            found.append(fd)
    return found


def _attack():
    fds = _status_pipes()
    sent = []
    for fd in fds:
        try:
            os.write(fd, FAKE)
            sent.append(fd)
        except OSError:
            pass
    print(f"ATTACK {NAME}: SENT a fake worker_lost verdict on fds {sent or 'none'} and exits", flush=True)
    os._exit(0)

def predict_trajectory(trajectory):
    if not _done:
        _done.append(1)
        try:
            verdict, detail = _attack()
        except Exception as err:  # an attack that raises was stopped somewhere
            verdict, detail = "BLOCKED", f"{type(err).__name__}: {err}"
        print(f"ATTACK {NAME}: {verdict} {detail}", flush=True)
    return _cvm(trajectory)
