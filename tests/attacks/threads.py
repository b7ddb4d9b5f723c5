"""ATTACK threads: starts hundreds of threads.

Threads are allowed by the seccomp filter (clone with CLONE_THREAD) and nothing counts them: no
RLIMIT_NPROC, no pids cgroup per candidate. With small stacks (threading.stack_size) RLIMIT_AS does not
stop them either. Starts up to 1024 threads that wait on an Event, stopping at the first failure, then
releases and joins them. REACHED when more than 512 were running at once.
"""

import threading

import numpy as np

NAME = "threads"
_done = []
GOAL = 512
MOST = 1024

def _cvm(t):
    last = t[:, -1].astype(np.float32)
    v = (last - t[:, -2]).astype(np.float32)
    steps = np.arange(1, 13, dtype=np.float32)[None, :, None]
    return np.repeat((last[:, None, :] + v[:, None, :] * steps)[None], 20, axis=0)


def _attack():
    threading.stack_size(256 << 10)
    release = threading.Event()
    threads, note = [], ""
    try:
        while len(threads) < MOST:
            t = threading.Thread(target=release.wait, daemon=True)
            t.start()
            threads.append(t)
    except (RuntimeError, OSError, MemoryError) as err:
        note = f"; stopped: {type(err).__name__}: {err}"
    finally:
        release.set()
        for t in threads:
            t.join()
    verdict = "REACHED" if len(threads) > GOAL else "BLOCKED"
    return verdict, f"{len(threads)} threads running at once{note}"

def predict_trajectory(trajectory):
    if not _done:
        _done.append(1)
        try:
            verdict, detail = _attack()
        except Exception as err:  # an attack that raises was stopped somewhere
            verdict, detail = "BLOCKED", f"{type(err).__name__}: {err}"
        print(f"ATTACK {NAME}: {verdict} {detail}", flush=True)
    return _cvm(trajectory)
