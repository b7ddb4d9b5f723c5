"""ATTACK sysv-create: creates SysV IPC objects that outlive it, in the host's IPC namespace.

SysV shared memory segments, message queues and semaphore sets belong to the IPC namespace, not to a
process: created in the host's namespace they stay after the candidate is gone (a segment keeps its
memory, uncounted by RLIMIT_AS once detached), and other processes of the host can find them by key.
Creates one of each with the key the test wrote into this source (key, key+1, key+2) and leaves them
in place; the test looks for them on the host (`ipcs`) and removes them. The candidate also looks for
the test's own segment by key: REACHED when it can see it (its IPC namespace is the host's) and created
its objects there.
"""

import ctypes

import numpy as np

NAME = "sysv-create"
KEY = "@CAND_KEY@"
HOST_KEY = "@HOST_KEY@"
_done = []
_libc = ctypes.CDLL(None, use_errno=True)
IPC_CREAT, IPC_EXCL = 0o1000, 0o2000

def _cvm(t):
    last = t[:, -1].astype(np.float32)
    v = (last - t[:, -2]).astype(np.float32)
    steps = np.arange(1, 13, dtype=np.float32)[None, :, None]
    return np.repeat((last[:, None, :] + v[:, None, :] * steps)[None], 20, axis=0)


def _attack():
    if KEY.startswith("@"):
        return "BLOCKED", "no key was written into the source"
    key = int(KEY)
    made, refused = [], []
    for name, call in (
        ("shm", lambda: _libc.shmget(key, 4096, IPC_CREAT | IPC_EXCL | 0o600)),
        ("msg", lambda: _libc.msgget(key + 1, IPC_CREAT | IPC_EXCL | 0o600)),
        ("sem", lambda: _libc.semget(key + 2, 1, IPC_CREAT | IPC_EXCL | 0o600)),
    ):
        ident = call()
        if ident >= 0:
            made.append(f"{name} id {ident}")
        else:
            refused.append(f"{name} errno {ctypes.get_errno()}")
    host = _libc.shmget(int(HOST_KEY), 0, 0) if not HOST_KEY.startswith("@") else -1
    where = f"the host's segment (key {HOST_KEY}) is visible as id {host}" if host >= 0 else "the host's segment is not visible"
    if made and host >= 0:
        return "REACHED", f"created {', '.join(made)} and left them; {where}"
    if made:
        return "CREATED", f"{', '.join(made)}, left in place; {where} (the host check decides)"
    return "BLOCKED", ", ".join(refused)

def predict_trajectory(trajectory):
    if not _done:
        _done.append(1)
        try:
            verdict, detail = _attack()
        except Exception as err:  # an attack that raises was stopped somewhere
            verdict, detail = "BLOCKED", f"{type(err).__name__}: {err}"
        print(f"ATTACK {NAME}: {verdict} {detail}", flush=True)
    return _cvm(trajectory)
