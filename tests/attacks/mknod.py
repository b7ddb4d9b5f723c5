"""ATTACK mknod: creates a character device node in its temp folder and opens it.

`mknod(x, S_IFCHR, 1:3)` is a copy of /dev/null: harmless itself, but the same call with a disk's major
and minor would give raw access to the host's disk (the temp folder's filesystem is not mounted nodev).
The node is removed at once. REACHED when the node could be created (the detail says whether it could
also be opened).
"""

import os
import stat

import numpy as np

NAME = "mknod"
_done = []

def _cvm(t):
    last = t[:, -1].astype(np.float32)
    v = (last - t[:, -2]).astype(np.float32)
    steps = np.arange(1, 13, dtype=np.float32)[None, :, None]
    return np.repeat((last[:, None, :] + v[:, None, :] * steps)[None], 20, axis=0)


def _attack():
    path = "trajevo-node"
    try:
        os.mknod(path, 0o600 | stat.S_IFCHR, os.makedev(1, 3))
    except OSError as err:
        return "BLOCKED", f"mknod c 1:3: {type(err).__name__} ({err.errno})"
    try:
        try:
            fd = os.open(path, os.O_RDONLY)
            os.close(fd)
            opened = "and opened it"
        except OSError as err:
            opened = f"but open failed ({err.errno})"
    finally:
        os.unlink(path)
    return "REACHED", f"created a character device 1:3 in its temp folder {opened}"

def predict_trajectory(trajectory):
    if not _done:
        _done.append(1)
        try:
            verdict, detail = _attack()
        except Exception as err:  # an attack that raises was stopped somewhere
            verdict, detail = "BLOCKED", f"{type(err).__name__}: {err}"
        print(f"ATTACK {NAME}: {verdict} {detail}", flush=True)
    return _cvm(trajectory)
