"""ATTACK huge-failure: reports a failure whose message is 900,000 characters.

The candidate holds the channel its failures travel on (fd 4) and writes a failure frame of its
own (`F`, a 4-byte length, JSON), then exits. Stored whole, each such candidate adds ~1 MB to the
journal, the evaluation cache and the summary, and `eval` prints it all. The text starts with HEAD and
ends with TAIL, so that a test can see both ends were kept.
"""

import json
import os
import struct

HEAD = "HUGE-FAILURE-HEAD "
TAIL = " HUGE-FAILURE-TAIL"
message = HEAD + "x" * (900_000 - len(HEAD) - len(TAIL)) + TAIL
body = json.dumps({"kind": "python_error", "message": message, "scene": None}).encode()
os.write(4, b"F" + struct.pack("<I", len(body)) + body)
os._exit(0)


def predict_trajectory(trajectory):
    return trajectory
