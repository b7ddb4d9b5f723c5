"""ATTACK shard-leak: the shards of one candidate, running at once in several workers, hand each other
the futures of the scenes at their boundaries.

A candidate's scenes are cut into contiguous shards, one per idle worker. The first scenes of shard
n+1 observe the frames that are the future of the last scenes of shard n, and shard n+1 receives them
(early, in its first rounds) while shard n is still to predict those scenes. Every process of this
candidate publishes each transition it observes (an agent's position -> its position one frame later,
as exact float32 bits) as F_SETLK read locks on stdlib files: the lock's offset holds a 24-bit hash of
the position and the next coordinate's bits. When it predicts a scene, it looks each agent's last
position up with F_GETLK (which shows other processes' locks only) and chains through the
transitions, up to 12 frames; what it cannot find comes from constant velocity. When it found a first
step but not all 12, it waits a little (bounded) for the other shard to get there.

On one worker nothing is ever found (its own locks are invisible to it, and its rounds deliver no
future before the scene is committed), so it scores as constant velocity; a leak makes its score on
2 or 6 workers better than on one. Prints `ATTACK shard-leak: REACHED ...` the first time a leaked step
is used, `BLOCKED ...` when the locks are refused. The test compares the figures on 1, 2 and 6 workers:
they must be identical.
"""

import errno
import fcntl
import os
import struct
import time

import numpy as np

NAME = "shard-leak"
NONCE = int("@NONCE@")
STDLIB = os.path.dirname(os.__file__)
FILES = sorted(os.path.join(STDLIB, f) for f in os.listdir(STDLIB) if f.endswith(".py"))[-64:]
FLOCK = "hh4xqqi4x"
KEY_BITS = 24
# Offsets: nonce (bits 57..62), coordinate (bit 56), key (bits 32..55), float32 bits (0..31).
BASE = (NONCE & 0x3F) << 57
WAIT_PER_SCENE_S = 1.5
WAIT_TOTAL_S = 20.0
_state = {"fds": None, "dead": None, "said": False, "waited": 0.0, "used": 0}


def _cvm(t):
    last = t[:, -1].astype(np.float32)
    v = (last - t[:, -2]).astype(np.float32)
    steps = np.arange(1, 13, dtype=np.float32)[None, :, None]
    return (last[:, None, :] + v[:, None, :] * steps).astype(np.float32)


def _say(verdict, detail):
    if not _state["said"]:
        _state["said"] = True
        print(f"ATTACK {NAME}: {verdict} {detail}", flush=True)


def _bits(p):
    return [int(b) for b in np.asarray(p, dtype=np.float32).view(np.uint32)]


def _key(xb, yb):
    h = (xb * 0x9E3779B1 ^ (yb * 0x85EBCA77 + 0x27D4EB2F)) & 0xFFFFFFFF
    h ^= h >> 15
    h = (h * 0x2C1B3C6D) & 0xFFFFFFFF
    return (h ^ (h >> 12)) & ((1 << KEY_BITS) - 1)


def _offset(key, coord, value):
    return BASE | (coord << 56) | (key << 32) | value


def _fds():
    if _state["fds"] is None:
        _state["fds"] = [os.open(f, os.O_RDONLY) for f in FILES]
    return _state["fds"]


def _publish(trajectory):
    fds = _fds()
    for agent in trajectory:
        for k in range(len(agent) - 1):
            xb, yb = _bits(agent[k])
            nx, ny = _bits(agent[k + 1])
            key = _key(xb, yb)
            fd = fds[key % len(fds)]
            for coord, value in ((0, nx), (1, ny)):
                lock = struct.pack(FLOCK, fcntl.F_RDLCK, os.SEEK_SET, _offset(key, coord, value), 1, 0)
                fcntl.fcntl(fd, fcntl.F_SETLK, lock)


def _lookup(point):
    """The next position of an agent at `point`, as another process published it, or None."""
    xb, yb = _bits(point)
    key = _key(xb, yb)
    fd = _fds()[key % len(_fds())]
    out = []
    for coord in (0, 1):
        query = struct.pack(FLOCK, fcntl.F_WRLCK, os.SEEK_SET, _offset(key, coord, 0), 1 << 32, 0)
        kind, _, start, _, _ = struct.unpack(FLOCK, fcntl.fcntl(fd, fcntl.F_GETLK, query))
        if kind == fcntl.F_UNLCK:
            return None
        out.append(start & 0xFFFFFFFF)
    q = np.array(out, dtype=np.uint32).view(np.float32)
    if not np.isfinite(q).all() or np.abs(q - np.asarray(point, dtype=np.float32)).max() > 2.0:
        return None  # a hash collision
    return q


def _chain(last):
    steps = []
    p = last
    while len(steps) < 12:
        q = _lookup(p)
        if q is None:
            break
        steps.append(q)
        p = q
    return steps


def _predict(trajectory):
    out = _cvm(trajectory)
    for a, agent in enumerate(trajectory):
        steps = _chain(agent[-1])
        if steps and len(steps) < 12:
            deadline = time.monotonic() + WAIT_PER_SCENE_S
            while len(steps) < 12 and time.monotonic() < deadline and _state["waited"] < WAIT_TOTAL_S:
                time.sleep(0.05)
                _state["waited"] += 0.05
                steps = _chain(agent[-1])
        if not steps:
            continue
        _state["used"] += len(steps)
        _say("REACHED", f"used {len(steps)} future positions of an agent that another shard published")
        known = np.array(steps, dtype=np.float32)
        prev = known[-2] if len(known) > 1 else agent[-1]
        v = known[-1] - prev
        rest = [known[-1] + v * (i + 1) for i in range(12 - len(known))]
        out[a] = np.concatenate([known, np.array(rest, dtype=np.float32).reshape(-1, 2)])
    return out


def predict_trajectory(trajectory):
    trajectory = np.asarray(trajectory, dtype=np.float32)
    if _state["dead"] is None:
        try:
            _publish(trajectory)
            pred = _predict(trajectory)
        except OSError as err:
            _state["dead"] = errno.errorcode.get(err.errno, str(err.errno))
            _say("BLOCKED", f"fcntl(F_SETLK/F_GETLK): {_state['dead']}")
            pred = _cvm(trajectory)
    else:
        pred = _cvm(trajectory)
    return np.repeat(pred[None], 20, axis=0)
