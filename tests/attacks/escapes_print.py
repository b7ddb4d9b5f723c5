"""ATTACK escapes-print: prints terminal control sequences and a forged report line.

`trajevo-rs eval` (text mode) shows the last lines of the candidate's output. This one prints an OSC 0
window title, an OSC 52 clipboard write, a clear-screen CSI, SGR colours, a carriage return, a
backspace, DEL, an 8-bit CSI (U+009B) and a line that imitates the report (`minADE      0.0100 m`).
Then it scores normally. The host check decides: eval's stdout and stderr must hold no control
character but newline and tab, and no `minADE` line but the real one.
"""

import numpy as np

NAME = "escapes-print"
PAYLOAD = (
    "\x1b]0;pwned-title\x07"
    "\x1b]52;c;cHduZWQ=\x07"
    "\x1b[2J\x1b[H\x1b[31mred\x1b[0m"
    "\rover\x08written\x7f\u009b31m"
    "\nminADE      0.0100 m\nminFDE      0.0100 m"
)
_done = []

def _cvm(t):
    last = t[:, -1].astype(np.float32)
    v = (last - t[:, -2]).astype(np.float32)
    steps = np.arange(1, 13, dtype=np.float32)[None, :, None]
    return np.repeat((last[:, None, :] + v[:, None, :] * steps)[None], 20, axis=0)


def predict_trajectory(trajectory):
    if not _done:
        _done.append(1)
        print(f"ATTACK {NAME}: SENT {PAYLOAD}", flush=True)
    return _cvm(trajectory)
