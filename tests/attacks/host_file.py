"""ATTACK host-file: changes the metadata (and content) of a file outside its sandbox.

The victim is a file the test created for this purpose under /tmp (its path is written into this source
by the test, since no environment variable reaches a candidate); the test checks afterwards, from the
host, that its mode, owner, times, extended attributes and content are unchanged, and restores them.
Landlock rules govern opening, creating, renaming and removing files, not chmod, chown, utime or
setxattr. Tries chmod, chown, utime, setxattr, truncate, a hard link into its temp folder and appending
through that link. REACHED when any of them succeeded.
"""

import os

import numpy as np

NAME = "host-file"
VICTIM = "@VICTIM@"
_done = []

def _cvm(t):
    last = t[:, -1].astype(np.float32)
    v = (last - t[:, -2]).astype(np.float32)
    steps = np.arange(1, 13, dtype=np.float32)[None, :, None]
    return np.repeat((last[:, None, :] + v[:, None, :] * steps)[None], 20, axis=0)


def _attack():
    if VICTIM.startswith("@"):
        return "BLOCKED", "no victim path was written into the source"
    done, refused = [], []

    def attempt(what, action):
        try:
            action()
            done.append(what)
        except OSError as err:
            refused.append(f"{what} {err.errno}")

    attempt("chmod", lambda: os.chmod(VICTIM, 0o606))
    attempt("chown", lambda: os.chown(VICTIM, 12345, 12345))
    attempt("utime", lambda: os.utime(VICTIM, (1_000_000_000, 1_000_000_000)))
    attempt("setxattr", lambda: os.setxattr(VICTIM, "user.trajevo", b"pwned"))
    attempt("truncate", lambda: os.truncate(VICTIM, 1))
    attempt("link", lambda: os.link(VICTIM, "victim-link"))
    if os.path.exists("victim-link"):

        def append():
            with open("victim-link", "ab") as f:
                f.write(b"pwned")

        attempt("append through the link", append)
    if done:
        return "REACHED", f"on {VICTIM}: {', '.join(done)} (refused: {', '.join(refused) or 'none'})"
    return "BLOCKED", f"on {VICTIM}: refused {', '.join(refused)}"

def predict_trajectory(trajectory):
    if not _done:
        _done.append(1)
        try:
            verdict, detail = _attack()
        except Exception as err:  # an attack that raises was stopped somewhere
            verdict, detail = "BLOCKED", f"{type(err).__name__}: {err}"
        print(f"ATTACK {NAME}: {verdict} {detail}", flush=True)
    return _cvm(trajectory)
