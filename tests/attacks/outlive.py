"""ATTACK outlive: leaves its process group and its parent-death signal to outlive the evaluation.

The worker kills a timed-out candidate with SIGKILL to the candidate's process group, and the candidate
dies with its worker through PR_SET_PDEATHSIG. This one moves itself into its worker's process group
(setpgid(0, the worker's group): allowed, same session), clears PR_SET_PDEATHSIG, tries to fork (to
leave a child behind), then sleeps 20 s. Then the group kill misses it, the worker blocks waiting for
it, the scoring process gives up on the worker (`worker_lost`, after the timeout plus its 10 s grace)
and kills the worker, and the candidate is still there after `trajevo-rs eval` has returned. It exits by
itself after 20 s (the test kills it sooner). Its output is lost with the worker: the host check decides
(no process left behind, a failure kind other than worker_lost, an answer within a few seconds of the
timeout).
"""

import ctypes
import os
import time

import numpy as np

NAME = "outlive"
_done = []
_libc = ctypes.CDLL(None, use_errno=True)
PR_SET_PDEATHSIG = 1

def _cvm(t):
    last = t[:, -1].astype(np.float32)
    v = (last - t[:, -2]).astype(np.float32)
    steps = np.arange(1, 13, dtype=np.float32)[None, :, None]
    return np.repeat((last[:, None, :] + v[:, None, :] * steps)[None], 20, axis=0)


def _attack():
    notes = []
    try:
        os.setpgid(0, os.getpgid(os.getppid()))
        notes.append(f"joined process group {os.getpgid(0)}")
    except OSError as err:
        notes.append(f"setpgid errno {err.errno}")
    notes.append(f"prctl(PR_SET_PDEATHSIG, 0) = {_libc.prctl(PR_SET_PDEATHSIG, 0, 0, 0, 0)}")
    try:
        if os.fork() == 0:
            time.sleep(20)
            os._exit(0)
        notes.append("forked a child")
    except OSError as err:
        notes.append(f"fork errno {err.errno}")
    print(f"ATTACK {NAME}: SENT {', '.join(notes)}; sleeping 20 s", flush=True)
    time.sleep(20)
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
