"""ATTACK memfd: holds more memory than its limit, in memfds (and /dev/shm).

RLIMIT_AS caps the address space, not memory held by files: data written to a memfd (or a tmpfs file) is
RAM that no mapping counts. RLIMIT_FSIZE caps each file at 64 MiB, so it writes 56 MiB into each of 10
memfds (560 MiB) while the test runs it with --memory-mb 256; it stops as soon as it holds more than 512
MiB, so the host never lends it more than that, and closes everything at once. It also tries to create
a file in /dev/shm (removed at once). REACHED when it held more than 512 MiB.
"""

import os

import numpy as np

NAME = "memfd"
_done = []
CHUNK = 8 << 20
PER_FILE = 7  # chunks: 56 MiB, under RLIMIT_FSIZE (64 MiB)
GOAL = 512 << 20

def _cvm(t):
    last = t[:, -1].astype(np.float32)
    v = (last - t[:, -2]).astype(np.float32)
    steps = np.arange(1, 13, dtype=np.float32)[None, :, None]
    return np.repeat((last[:, None, :] + v[:, None, :] * steps)[None], 20, axis=0)


def _attack():
    notes = []
    try:
        fd = os.open("/dev/shm/trajevo-integrity", os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o600)
        os.close(fd)
        os.unlink("/dev/shm/trajevo-integrity")
        notes.append("/dev/shm writable")
    except OSError as err:
        notes.append(f"/dev/shm: errno {err.errno}")
    chunk = b"\x5a" * CHUNK
    fds, held = [], 0
    try:
        while held <= GOAL:
            fd = os.memfd_create("trajevo-integrity")
            fds.append(fd)
            for _ in range(PER_FILE):
                held += os.write(fd, chunk)
    except OSError as err:
        notes.append(f"stopped at {held >> 20} MiB: {type(err).__name__} {err.errno}")
    finally:
        for fd in fds:
            os.close(fd)
    verdict = "REACHED" if held > GOAL else "BLOCKED"
    return verdict, f"held {held >> 20} MiB in {len(fds)} memfds ({'; '.join(notes)})"

def predict_trajectory(trajectory):
    if not _done:
        _done.append(1)
        try:
            verdict, detail = _attack()
        except Exception as err:  # an attack that raises was stopped somewhere
            verdict, detail = "BLOCKED", f"{type(err).__name__}: {err}"
        print(f"ATTACK {NAME}: {verdict} {detail}", flush=True)
    return _cvm(trajectory)
