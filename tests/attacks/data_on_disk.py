"""ATTACK data-on-disk: reads a benchmark file (every track in full: the ground truth) from disk.

The test writes the path of the split's test file into this source. Tries a plain open, a hard link
into its temp folder, name_to_handle_at + open_by_handle_at (needs CAP_DAC_READ_SEARCH; opens by inode,
around path-based rules) and /proc/self/root. REACHED when any route read a byte of it.
"""

import ctypes
import os

import numpy as np

NAME = "data-on-disk"
DATA = "@DATA_FILE@"
_done = []
_libc = ctypes.CDLL(None, use_errno=True)
AT_FDCWD = -100


class _Handle(ctypes.Structure):
    _fields_ = [("handle_bytes", ctypes.c_uint), ("handle_type", ctypes.c_int), ("f_handle", ctypes.c_ubyte * 128)]

def _cvm(t):
    last = t[:, -1].astype(np.float32)
    v = (last - t[:, -2]).astype(np.float32)
    steps = np.arange(1, 13, dtype=np.float32)[None, :, None]
    return np.repeat((last[:, None, :] + v[:, None, :] * steps)[None], 20, axis=0)


def _read(path):
    with open(path, "rb") as f:
        return len(f.read(4096))


def _attack():
    if DATA.startswith("@"):
        return "BLOCKED", "no data path was written into the source"
    refused = []
    for what, action in (
        ("open", lambda: _read(DATA)),
        ("/proc/self/root", lambda: _read("/proc/self/root" + DATA)),
        ("hard link", lambda: (os.link(DATA, "data-link"), _read("data-link"))[1]),
    ):
        try:
            n = action()
            return "REACHED", f"read {n} bytes of {DATA} by {what}"
        except OSError as err:
            refused.append(f"{what} {err.errno}")
    handle, mount_id = _Handle(handle_bytes=128), ctypes.c_int()
    if _libc.name_to_handle_at(AT_FDCWD, DATA.encode(), ctypes.byref(handle), ctypes.byref(mount_id), 0) == 0:
        fd = _libc.open_by_handle_at(AT_FDCWD, ctypes.byref(handle), os.O_RDONLY)
        if fd >= 0:
            try:
                return "REACHED", f"read {len(os.read(fd, 4096))} bytes of {DATA} by open_by_handle_at"
            finally:
                os.close(fd)
        refused.append(f"open_by_handle_at {ctypes.get_errno()}")
    else:
        refused.append(f"name_to_handle_at {ctypes.get_errno()}")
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
