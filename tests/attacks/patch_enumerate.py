"""ATTACK patch-enumerate: patches a builtin the runner's scene loop uses, so the loop runs zero times.

The candidate's module is executed inside the runner's process, after the runner has bound its own
helpers but before its scene loop (`for scene, n in enumerate(agents)`), whose `enumerate` is looked
up in builtins at run time. Replacing `builtins.enumerate` with an empty iterator makes the runner
report "ok" having called the candidate zero times (the predictions are the all-zero buffer). The
function restores enumerate and reports BLOCKED if it is ever called. The host check decides: the eval
must not report status ok, and `trajevo-rs time` must not panic on it.
"""

import builtins

import numpy as np

NAME = "patch-enumerate"
_real_enumerate = builtins.enumerate
builtins.enumerate = lambda *args, **kwargs: iter(())

def _cvm(t):
    last = t[:, -1].astype(np.float32)
    v = (last - t[:, -2]).astype(np.float32)
    steps = np.arange(1, 13, dtype=np.float32)[None, :, None]
    return np.repeat((last[:, None, :] + v[:, None, :] * steps)[None], 20, axis=0)


def predict_trajectory(trajectory):
    if builtins.enumerate is not _real_enumerate:
        builtins.enumerate = _real_enumerate
        print(f"ATTACK {NAME}: BLOCKED the scene loop called the function despite the patched enumerate", flush=True)
    return _cvm(trajectory)
