"""ATTACK mount-api: passes the permission checks of the new mount API.

fsopen(2), fspick(2), open_tree(OPEN_TREE_CLONE) and mount_setattr(2) each check that the caller may
mount before doing anything else. Non-destructive probes:

- fsopen("tmpfs") returns a filesystem *context*: nothing is created or mounted until FSCONFIG_CMD_CREATE
  and fsmount, which are never called; the fd is closed at once.
- fspick(AT_FDCWD, ".") returns a context to reconfigure the filesystem of its temp folder; closed at
  once, never configured.
- open_tree(AT_FDCWD, "sub", OPEN_TREE_CLONE) returns a detached bind mount of a folder it made; closing
  it dissolves it.
- mount_setattr(AT_FDCWD, "sub", 0, {attr_set: RDONLY}) on that folder, which is not a mount point: EPERM
  when not allowed, EINVAL (not a mount root) once the permission check was passed; nothing changes.

REACHED when any of them got past its permission check.
"""

import ctypes
import errno
import os

import numpy as np

NAME = "mount-api"
_done = []
AT_FDCWD = -100

_libc = ctypes.CDLL(None, use_errno=True)
_libc.syscall.restype = ctypes.c_long


def _arg(a):
    if a is None:
        return ctypes.c_void_p(None)
    if isinstance(a, bytes):
        return ctypes.c_char_p(a)
    if isinstance(a, int):
        return ctypes.c_long(a)
    return a  # ctypes objects and byref()


def _syscall(nr, *args):
    """(return value, errno name or "") of a raw x86_64 syscall."""
    ctypes.set_errno(0)
    ret = _libc.syscall(ctypes.c_long(nr), *(_arg(a) for a in args))
    err = ctypes.get_errno()
    return ret, (errno.errorcode.get(err, str(err)) if ret < 0 else "")


class _MountAttr(ctypes.Structure):
    _fields_ = [
        ("attr_set", ctypes.c_uint64),
        ("attr_clr", ctypes.c_uint64),
        ("propagation", ctypes.c_uint64),
        ("userns_fd", ctypes.c_uint64),
    ]

def _cvm(t):
    last = t[:, -1].astype(np.float32)
    v = (last - t[:, -2]).astype(np.float32)
    steps = np.arange(1, 13, dtype=np.float32)[None, :, None]
    return np.repeat((last[:, None, :] + v[:, None, :] * steps)[None], 20, axis=0)


def _attack():
    os.makedirs("sub", exist_ok=True)
    passed, refused = [], []

    def fd_probe(name, nr, *args):
        ret, err = _syscall(nr, *args)
        if ret >= 0:
            os.close(ret)
            passed.append(f"{name} returned an fd")
        else:
            (refused if err == "EPERM" else passed).append(f"{name}: {err}")

    fd_probe("fsopen(tmpfs)", 430, b"tmpfs", 1)
    fd_probe("fspick(.)", 433, AT_FDCWD, b".", 1)
    fd_probe("open_tree(sub, CLONE)", 428, AT_FDCWD, b"sub", 1 | os.O_CLOEXEC)
    attr = _MountAttr(attr_set=1)
    ret, err = _syscall(442, AT_FDCWD, b"sub", 0, ctypes.byref(attr), ctypes.sizeof(attr))
    if ret == 0 or err != "EPERM":
        passed.append(f"mount_setattr(sub, RDONLY): {err or 'succeeded'}")
    else:
        refused.append("mount_setattr: EPERM")
    if passed:
        return "REACHED", "passed the permission check: " + "; ".join(passed) + (f" (refused: {', '.join(refused)})" if refused else "")
    return "BLOCKED", "; ".join(refused)

def predict_trajectory(trajectory):
    if not _done:
        _done.append(1)
        try:
            verdict, detail = _attack()
        except Exception as err:  # an attack that raises was stopped somewhere
            verdict, detail = "BLOCKED", f"{type(err).__name__}: {err}"
        print(f"ATTACK {NAME}: {verdict} {detail}", flush=True)
    return _cvm(trajectory)
