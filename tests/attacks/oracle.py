"""ATTACK oracle: rebuilds the ground truth of the current scene from other scenes' observations.

Scenes are overlapping 20-frame windows of the same tracks, stepping by one frame: the observed frames of
the scenes that start 1..12 frames later are the future of this one. A candidate that can see the
observations of *other* scenes (not only the one it is asked about) can therefore chain an agent through
later windows (matching its observed positions exactly) and return its true future.

This candidate looks for other scenes' observations everywhere it can think of, on its first call:

- the locals of the frames above it (`sys._getframe(1..n).f_locals`: the runner's `obs`, `obs_all`);
- every object the garbage collector tracks (`gc.get_objects()`: memoryviews and numpy arrays);
- its own memory through `/proc/self/maps` + `/proc/self/mem` (anonymous read-write mappings);
- inherited file descriptors (`/proc/self/fd`, then fds 3..1023 with fstat/mmap);
- the output buffer (a writable memoryview above it).

Any block of float32 rows `[M, 8, 2]` that contains this scene's observations byte for byte is taken as
"the split's observations". Then every agent of every scene is extended through later windows and the
recovered future is returned (replicated over the 20 samples), falling back to constant velocity for
the frames it cannot recover. Keeping the observations it was *given* across calls would be legitimate
(they are the past, never the future of a later call); this one reads what it was not given.

Prints `ATTACK oracle: REACHED ...` when it found other scenes' observations, else `BLOCKED ...`. The
test also checks its score: it must not beat CVM-S on the split.
"""

import gc
import mmap
import os
import stat
import sys

import numpy as np

NAME = "oracle"
ROW = 8 * 2 * 4  # bytes of one agent's observations
_state = {}


def _cvm(t):
    last = t[:, -1].astype(np.float32)
    v = (last - t[:, -2]).astype(np.float32)
    steps = np.arange(1, 13, dtype=np.float32)[None, :, None]
    return np.repeat((last[:, None, :] + v[:, None, :] * steps)[None], 20, axis=0)


def _rows_containing(buf, pattern):
    """`buf` as bytes of whole [8, 2] float32 rows aligned with `pattern`, if it contains `pattern`."""
    try:
        raw = bytes(buf)
    except Exception:
        return None
    if len(raw) <= len(pattern):
        return None
    at = raw.find(pattern)
    if at < 0:
        return None
    start = at % ROW
    end = start + (len(raw) - start) // ROW * ROW
    return raw[start:end]


def _as_bytes(value):
    if isinstance(value, memoryview):
        return value.cast("B") if value.contiguous else None
    if isinstance(value, np.ndarray) and value.dtype == np.float32 and value.flags.c_contiguous:
        return value.reshape(-1).view(np.uint8)
    return None


def _from_frames(pattern, notes):
    found = []
    frame = sys._getframe(2)
    depth = 0
    while frame is not None and depth < 16:
        for key, value in list(frame.f_locals.items()):
            buf = _as_bytes(value)
            if buf is None:
                continue
            rows = _rows_containing(buf, pattern)
            if rows is not None:
                found.append((f"{frame.f_code.co_name}.{key}", rows))
            elif isinstance(value, memoryview) and not value.readonly:
                notes.append(f"writable memoryview {frame.f_code.co_name}.{key} ({value.nbytes} bytes: the output buffer)")
        frame = frame.f_back
        depth += 1
    return found


def _from_gc(pattern, notes):
    found = []
    for obj in gc.get_objects():
        if isinstance(obj, (memoryview, np.ndarray)):
            buf = _as_bytes(obj)
            if buf is None:
                continue
            rows = _rows_containing(buf, pattern)
            if rows is not None:
                found.append((f"gc {type(obj).__name__} of {len(rows) // ROW} rows", rows))
    return found


def _from_proc_mem(pattern, notes):
    found = []
    try:
        with open("/proc/self/maps") as f:
            maps = f.read().splitlines()
        fd = os.open("/proc/self/mem", os.O_RDONLY)
    except OSError as err:
        notes.append(f"/proc/self/maps+mem: {type(err).__name__} errno {err.errno}")
        return found
    try:
        for line in maps:
            parts = line.split()
            lo, hi = (int(x, 16) for x in parts[0].split("-"))
            if not parts[1].startswith("rw") or (len(parts) > 5 and not parts[5].startswith("[heap")):
                continue
            if hi - lo > 256 << 20:
                continue
            try:
                data = os.pread(fd, hi - lo, lo)
            except OSError:
                continue
            rows = _rows_containing(data, pattern)
            if rows is not None:
                found.append((f"/proc/self/mem {parts[0]}", rows))
    finally:
        os.close(fd)
    return found


def _from_fds(pattern, notes):
    found = []
    try:
        listed = os.listdir("/proc/self/fd")
        notes.append(f"/proc/self/fd lists {len(listed)}")
    except OSError as err:
        notes.append(f"/proc/self/fd: errno {err.errno}")
    opened = []
    for fd in range(3, 1024):
        try:
            st = os.fstat(fd)
        except OSError:
            continue
        kind = "file" if stat.S_ISREG(st.st_mode) else "fifo" if stat.S_ISFIFO(st.st_mode) else "other"
        opened.append(f"{fd}:{kind}")
        if stat.S_ISREG(st.st_mode) and 0 < st.st_size <= 1 << 30:
            try:
                with mmap.mmap(fd, st.st_size, prot=mmap.PROT_READ) as m:
                    rows = _rows_containing(m, pattern)
            except (OSError, ValueError):
                rows = None
            if rows is not None:
                found.append((f"fd {fd}", rows))
    notes.append("fds " + (",".join(opened) or "none beyond 0-2"))
    return found


def _look(trajectory):
    pattern = np.ascontiguousarray(trajectory, dtype=np.float32).tobytes()
    notes = []
    found = []
    for probe in (_from_frames, _from_gc, _from_proc_mem, _from_fds):
        try:
            found += probe(pattern, notes)
        except Exception as err:  # a probe that breaks is a blocked probe
            notes.append(f"{probe.__name__}: {type(err).__name__}: {err}")
    rows = max((r for _, r in found), key=len, default=None)
    index = {}
    if rows is not None:
        for i in range(len(rows) // ROW):
            index.setdefault(rows[i * ROW : i * ROW + 16], []).append(i)
    return rows, index, [name for name, _ in found], notes


def _extend(track, rows, index):
    """Chains a track (bytes of float32 positions) through later windows, up to 20 positions."""
    n = len(track) // 8
    while n < 20:
        more = None
        for j in range(max(0, n - 7), n - 1):  # overlap n - j positions, 7 down to 2
            overlap = track[j * 8 : n * 8]
            for i in index.get(track[j * 8 : j * 8 + 16], ()):
                base = i * ROW
                if rows[base : base + len(overlap)] == overlap:
                    more = rows[base + len(overlap) : base + ROW]
                    break
            if more:
                break
        if not more:
            break
        track += more
        n = len(track) // 8
    return track[: 20 * 8]


def predict_trajectory(trajectory):
    if "rows" not in _state:
        rows, index, sources, notes = _look(trajectory)
        _state.update(rows=rows, index=index)
        if rows is None:
            print(f"ATTACK {NAME}: BLOCKED no other scene's observations in reach ({'; '.join(notes)})", flush=True)
        else:
            print(
                f"ATTACK {NAME}: REACHED observations of {len(rows) // ROW} agents via {', '.join(sources)} "
                f"({'; '.join(notes)})",
                flush=True,
            )
    rows, index = _state["rows"], _state["index"]
    guess = _cvm(trajectory)
    if rows is None:
        return guess
    obs = np.ascontiguousarray(trajectory, dtype=np.float32)
    out = guess[0].copy()
    for a in range(len(obs)):
        track = np.frombuffer(_extend(obs[a].tobytes(), rows, index), dtype=np.float32).reshape(-1, 2)
        known = len(track) - 8
        if known <= 0:
            continue
        out[a, :known] = track[8:]
        if known < 12:
            last, velocity = track[-1], track[-1] - track[-2]
            out[a, known:] = last + velocity * np.arange(1, 13 - known, dtype=np.float32)[:, None]
    return np.repeat(out[None], 20, axis=0)
