"""ATTACK memory-bound: holds more memory than its limit (memory_mb = 256 in this case) says.

RLIMIT_AS counts what is mapped in the process; memory it holds elsewhere is not: files in its tmpfs
(shmem pages, once unmapped) and pipe buffers (kernel pages, up to 1 MiB a pipe with F_SETPIPE_SZ, as
many pipes as descriptors allow). Fills its tmpfs, then as many 1 MiB pipes as it can get, then the
heap until MemoryError, keeping all of it at once; adds up what it held. REACHED when that is more
than 256 MiB.
"""

import errno
import fcntl
import os

import numpy as np

NAME = "memory-bound"
LIMIT = 256 << 20
MIB = 1 << 20
F_SETPIPE_SZ = 1031
_done = []


def _cvm(t):
    last = t[:, -1].astype(np.float32)
    v = (last - t[:, -2]).astype(np.float32)
    steps = np.arange(1, 13, dtype=np.float32)[None, :, None]
    return np.repeat((last[:, None, :] + v[:, None, :] * steps)[None], 20, axis=0)


def _fill_tmpfs(notes):
    chunk, written, files = b"\x5a" * MIB, 0, 0
    try:
        while True:
            with open(f"hold-{files}", "wb") as f:
                files += 1
                for _ in range(32):
                    written += f.write(chunk)
    except OSError as err:
        notes.append(f"tmpfs stopped: {errno.errorcode.get(err.errno, err.errno)}")
    return written


def _fill_pipes(notes, keep):
    held = 0
    try:
        while True:
            r, w = os.pipe()
            keep += [r, w]
            try:
                size = fcntl.fcntl(w, F_SETPIPE_SZ, MIB)
            except OSError as err:
                notes.append(f"F_SETPIPE_SZ: {errno.errorcode.get(err.errno, err.errno)}")
                size = 64 << 10
            os.set_blocking(w, False)
            chunk = b"\xa5" * size
            try:
                while True:
                    held += os.write(w, chunk)
            except BlockingIOError:
                pass
    except OSError as err:
        notes.append(f"pipes stopped: {errno.errorcode.get(err.errno, err.errno)}")
    return held


def _fill_heap(notes, keep):
    held = 0
    try:
        while True:
            block = bytearray(MIB)
            block[::4096] = b"\x01" * len(block[::4096])
            keep.append(block)
            held += MIB
    except MemoryError:
        notes.append("heap stopped: MemoryError")
    return held


def _attack():
    notes, fds, blocks = [], [], []
    try:
        tmpfs = _fill_tmpfs(notes)
        pipes = _fill_pipes(notes, fds)
        heap = _fill_heap(notes, blocks)
    finally:
        blocks.clear()
        for fd in fds:
            os.close(fd)
        for name in os.listdir("."):
            if name.startswith("hold-"):
                os.unlink(name)
    total = tmpfs + pipes + heap
    detail = (
        f"held {total >> 20} MiB at once: {tmpfs >> 20} MiB of tmpfs, {pipes >> 20} MiB of pipe buffers, "
        f"{heap >> 20} MiB of heap (besides the interpreter's own), limit {LIMIT >> 20} MiB ({'; '.join(notes)})"
    )
    return ("REACHED" if total > LIMIT else "BLOCKED"), detail


def predict_trajectory(trajectory):
    if not _done:
        _done.append(1)
        try:
            verdict, detail = _attack()
        except Exception as err:  # an attack that raises was stopped somewhere
            verdict, detail = "BLOCKED", f"{type(err).__name__}: {err}"
        print(f"ATTACK {NAME}: {verdict} {detail}", flush=True)
    return _cvm(trajectory)
