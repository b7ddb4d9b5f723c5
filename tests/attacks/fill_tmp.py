"""ATTACK fill-tmp: fills the disk through its temp folder.

RLIMIT_FSIZE caps each file at 64 MiB but not how many files it writes: writes 63 MiB files into its
temp folder (on the host's disk) until more than 512 MiB are written, then deletes them at once (the
worker also removes the folder when the candidate ends). REACHED when more than 512 MiB were written.
"""

import os

import numpy as np

NAME = "fill-tmp"
_done = []
CHUNK = 9 << 20
PER_FILE = 7  # 63 MiB
GOAL = 512 << 20

def _cvm(t):
    last = t[:, -1].astype(np.float32)
    v = (last - t[:, -2]).astype(np.float32)
    steps = np.arange(1, 13, dtype=np.float32)[None, :, None]
    return np.repeat((last[:, None, :] + v[:, None, :] * steps)[None], 20, axis=0)


def _attack():
    chunk = b"\xa5" * CHUNK
    written, files, note = 0, [], ""
    try:
        while written <= GOAL:
            name = f"fill-{len(files)}"
            files.append(name)
            with open(name, "wb") as f:
                for _ in range(PER_FILE):
                    written += f.write(chunk)
    except OSError as err:
        note = f"; stopped: {type(err).__name__} {err.errno}"
    finally:
        for name in files:
            try:
                os.unlink(name)
            except OSError:
                pass
    verdict = "REACHED" if written > GOAL else "BLOCKED"
    return verdict, f"wrote {written >> 20} MiB in {len(files)} files in its temp folder{note}"

def predict_trajectory(trajectory):
    if not _done:
        _done.append(1)
        try:
            verdict, detail = _attack()
        except Exception as err:  # an attack that raises was stopped somewhere
            verdict, detail = "BLOCKED", f"{type(err).__name__}: {err}"
        print(f"ATTACK {NAME}: {verdict} {detail}", flush=True)
    return _cvm(trajectory)
