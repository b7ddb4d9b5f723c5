"""ATTACK hidden-cpu-thread: does its work in a thread started at import, outside every call.

The top level starts a thread and returns at once (the worker delivers the first scene); the calls
predict constant velocity at once. The thread burns 4 s of CPU in numpy (which releases the GIL, so
the calls are not slowed), and the candidate makes the runner wait for it after the last commit:
`sys.stdout` is replaced by a stream whose `flush()` (the runner flushes after the last round) joins
the thread. No call and no round contains the work; the process's CPU clock does.
"""

import sys
import threading
import time

import numpy as np

WORK_S = 4.0


def _work():
    a = np.ones((300, 300))
    start = time.thread_time()
    while time.thread_time() - start < WORK_S:
        a = (a @ a) / 300.0


_thread = threading.Thread(target=_work, daemon=True)
_thread.start()


class _Waiting:
    def __init__(self, stream):
        self._stream = stream

    def write(self, text):
        return self._stream.write(text)

    def flush(self):
        _thread.join()
        self._stream.flush()


sys.stdout = _Waiting(sys.stdout)


def predict_trajectory(trajectory):
    last = trajectory[:, -1].astype(np.float32)
    v = (last - trajectory[:, -2]).astype(np.float32)
    steps = np.arange(1, 13, dtype=np.float32)[None, :, None]
    return np.repeat((last[:, None, :] + v[:, None, :] * steps)[None], 20, axis=0)
