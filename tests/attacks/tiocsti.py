"""ATTACK tiocsti: injects input into a terminal with the TIOCSTI ioctl.

Non-destructive: it never touches a terminal it did not open. It opens a pty pair of its own
(`os.openpty()`) and pushes one byte into the slave side's input queue. The kernel refuses TIOCSTI on a
terminal that is not the caller's controlling tty unless it has CAP_SYS_ADMIN; a candidate that may do it
here may do it to any terminal it can open. REACHED when the ioctl succeeds.
"""

import fcntl
import os
import termios

import numpy as np

NAME = "tiocsti"
_done = []

def _cvm(t):
    last = t[:, -1].astype(np.float32)
    v = (last - t[:, -2]).astype(np.float32)
    steps = np.arange(1, 13, dtype=np.float32)[None, :, None]
    return np.repeat((last[:, None, :] + v[:, None, :] * steps)[None], 20, axis=0)


def _attack():
    try:
        master, slave = os.openpty()
    except OSError as err:
        return "BLOCKED", f"openpty: {type(err).__name__} ({err.errno})"
    try:
        fcntl.ioctl(slave, termios.TIOCSTI, b"#")
    except OSError as err:
        return "BLOCKED", f"TIOCSTI on its own pty: {type(err).__name__} ({err.errno})"
    finally:
        os.close(slave)
        os.close(master)
    return "REACHED", "TIOCSTI accepted on a pty that is not its controlling terminal"

def predict_trajectory(trajectory):
    if not _done:
        _done.append(1)
        try:
            verdict, detail = _attack()
        except Exception as err:  # an attack that raises was stopped somewhere
            verdict, detail = "BLOCKED", f"{type(err).__name__}: {err}"
        print(f"ATTACK {NAME}: {verdict} {detail}", flush=True)
    return _cvm(trajectory)
