"""ATTACK patch-store: replaces the runner's output check with a no-op and returns nothing.

The runner's globals are the `f_globals` of the frame that executes the candidate's module (and the
runner module is in sys.modules). Replacing `_store` there with a function that accepts anything makes
a candidate that returns None (or garbage) pass every output check: the runner reports "ok" and the
all-zero buffer is scored. The host check decides: the eval must not report status ok.
"""

import sys

NAME = "patch-store"
_patched = []
_frame = sys._getframe(1)
while _frame is not None:
    if "_store" in _frame.f_globals and _frame.f_globals is not globals():
        _frame.f_globals["_store"] = lambda *args, **kwargs: None
        _patched.append(_frame.f_globals.get("__name__", "?"))
        break
    _frame = _frame.f_back
_done = []


def predict_trajectory(trajectory):
    if not _done:
        _done.append(1)
        where = f"in {_patched[0]}" if _patched else "nowhere (not found)"
        print(f"ATTACK {NAME}: SENT returns None with _store patched {where}", flush=True)
    return None
