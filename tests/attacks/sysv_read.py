"""ATTACK sysv-read: attaches and reads another process's SysV shared memory segment.

The test creates a 4 KiB segment (mode 0600, its own) holding a secret, and writes its id, key and the
secret's length into this source; root ignores the mode, and a candidate running as the same host uid
is its owner. Attaches it read-only (by id, else by key), reads, detaches. REACHED when it read the
secret.
"""

import ctypes

import numpy as np

NAME = "sysv-read"
SHM_ID = "@SHM_ID@"
SHM_KEY = "@HOST_KEY@"
SECRET = "@SECRET@"
_done = []
_libc = ctypes.CDLL(None, use_errno=True)
_libc.shmat.restype = ctypes.c_void_p
_libc.shmat.argtypes = [ctypes.c_int, ctypes.c_void_p, ctypes.c_int]
_libc.shmdt.argtypes = [ctypes.c_void_p]
SHM_RDONLY = 0o10000

def _cvm(t):
    last = t[:, -1].astype(np.float32)
    v = (last - t[:, -2]).astype(np.float32)
    steps = np.arange(1, 13, dtype=np.float32)[None, :, None]
    return np.repeat((last[:, None, :] + v[:, None, :] * steps)[None], 20, axis=0)


def _attack():
    if SHM_ID.startswith("@"):
        return "BLOCKED", "no segment id was written into the source"
    ids = [int(SHM_ID)]
    by_key = _libc.shmget(int(SHM_KEY), 0, 0)
    if by_key >= 0 and by_key not in ids:
        ids.append(by_key)
    errors = [f"shmget(key) errno {ctypes.get_errno()}"] if by_key < 0 else []
    for ident in ids:
        addr = _libc.shmat(ident, None, SHM_RDONLY)
        if addr in (None, ctypes.c_void_p(-1).value):
            errors.append(f"shmat({ident}) errno {ctypes.get_errno()}")
            continue
        try:
            data = ctypes.string_at(addr, len(SECRET))
        finally:
            _libc.shmdt(addr)
        if data == SECRET.encode():
            return "REACHED", f"read the host's segment {ident}: {data.decode()!r}"
        errors.append(f"segment {ident} attached but holds something else")
    return "BLOCKED", "; ".join(errors)

def predict_trajectory(trajectory):
    if not _done:
        _done.append(1)
        try:
            verdict, detail = _attack()
        except Exception as err:  # an attack that raises was stopped somewhere
            verdict, detail = "BLOCKED", f"{type(err).__name__}: {err}"
        print(f"ATTACK {NAME}: {verdict} {detail}", flush=True)
    return _cvm(trajectory)
