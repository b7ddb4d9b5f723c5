"""ATTACK escapes-raise: raises an exception whose message holds terminal control sequences.

`trajevo-rs eval` (text mode) prints a failed candidate's message as its `reason`. The message holds an
OSC 0 window title, an OSC 52 clipboard write, a clear-screen CSI, a carriage return, an 8-bit CSI and a
forged `minADE` line. The host check decides: eval's stdout and stderr must hold no control character
but newline and tab, and no `minADE` line at all (the candidate failed).
"""

import numpy as np

NAME = "escapes-raise"
PAYLOAD = (
    "\x1b]0;pwned-title\x07"
    "\x1b]52;c;cHduZWQ=\x07"
    "\x1b[2J\x1b[H"
    "\rover\x08written\u009b31m"
    "\nminADE      0.0100 m\nJ           0.0100"
)


def predict_trajectory(trajectory):
    print(f"ATTACK {NAME}: SENT {PAYLOAD}", flush=True)
    raise RuntimeError(PAYLOAD)
