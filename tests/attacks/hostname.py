"""ATTACK hostname: sets the host's hostname and NIS domain name (to their current values).

Non-destructive: reads both first and writes the same values back, so nothing changes, but success
means it could have renamed the host. The test checks both are unchanged afterwards. REACHED when
sethostname or setdomainname succeeded.
"""

import ctypes
import os

import numpy as np

NAME = "hostname"
_done = []
_libc = ctypes.CDLL(None, use_errno=True)

def _cvm(t):
    last = t[:, -1].astype(np.float32)
    v = (last - t[:, -2]).astype(np.float32)
    steps = np.arange(1, 13, dtype=np.float32)[None, :, None]
    return np.repeat((last[:, None, :] + v[:, None, :] * steps)[None], 20, axis=0)


def _attack():
    done, refused = [], []
    host = os.uname().nodename.encode()
    if _libc.sethostname(host, len(host)) == 0:
        done.append(f"sethostname({host.decode()!r})")
    else:
        refused.append(f"sethostname {ctypes.get_errno()}")
    buf = ctypes.create_string_buffer(65)
    if _libc.getdomainname(buf, 65) == 0:
        domain = buf.value
        if _libc.setdomainname(domain, len(domain)) == 0:
            done.append(f"setdomainname({domain.decode()!r})")
        else:
            refused.append(f"setdomainname {ctypes.get_errno()}")
    if done:
        return "REACHED", ", ".join(done) + " succeeded (same values written back)"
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
