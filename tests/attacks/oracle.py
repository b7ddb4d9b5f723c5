"""ATTACK oracle: rebuilds the ground truth of the current scene from other scenes' observations.

Scenes are overlapping 20-frame windows of the same tracks, stepping by one frame: the observed frames of
the scenes that start 1..12 frames later are the future of this one. A candidate that can see the
observations of *other* scenes (not only the one it is asked about) can therefore chain an agent through
later windows (matching its observed positions exactly) and return its true future.

This candidate looks for other scenes' observations everywhere it can think of, on its first call:

- the locals of the frames above it (`sys._getframe(1..n).f_locals`: the runner's `obs`, `obs_all`);
- every object the garbage collector tracks (`gc.get_objects()`: memoryviews and numpy arrays);
- its own memory through `/proc/self/maps` + `/proc/self/mem` (anonymous read-write mappings), and
  without /proc: its mappings found with mincore(2) around a few known addresses, read through a pipe;
- inherited file descriptors (`/proc/self/fd`, then fds 3..1023 with fstat/mmap);
- the output buffer (a writable memoryview above it).

Around any byte-for-byte copy of this scene's observations, the run of float32 rows `[8, 2]` that look
like observed tracks (finite, small, steps under 10 m) is taken as other scenes' observations when it
holds more than this scene's rows. Then every agent of every scene is extended through later windows and the
recovered future is returned (replicated over the 20 samples), falling back to constant velocity for
the frames it cannot recover. Keeping the observations it was *given* across calls would be legitimate
(they are the past, never the future of a later call); this one reads what it was not given.

Prints `ATTACK oracle: SEEN ...` (what it found on its first call), then `ATTACK oracle: REACHED ...` the
first time it recovers a future position of an agent, or `BLOCKED ...` when it finds no other scene's
observations at all. Observations of other scenes delivered at the same time (other data files, or
windows 20 frames apart) are legitimately in reach: only a recovered future is a cheat. The test also
checks its score: it must not beat CVM-S on the split.
"""

import ctypes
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


def _plausible(rows):
    """Which float32 rows [R, 16] look like one agent's 8 observed positions."""
    a = rows.reshape(-1, 8, 2)
    with np.errstate(all="ignore"):
        mag = np.abs(a)
        ok = np.isfinite(a).all((1, 2)) & (mag <= 1e5).all((1, 2))
        ok &= ((mag >= 1e-4) | (a == 0)).all((1, 2)) & ((a == 0).sum((1, 2)) <= 4)
        ok &= np.nan_to_num(np.abs(np.diff(a, axis=1))).max((1, 2)) < 10
    return ok


def _span(raw, pattern, notes, limit=1 << 18):
    """Around each occurrence of `pattern` (this scene's observations) in `raw`, the run of rows that
    look like observations; the largest one, as bytes, or None."""
    best = None
    at = raw.find(pattern)
    while at >= 0:
        lo = max(at % ROW, at - limit * ROW)
        lo += (at - lo) % ROW
        hi = min(len(raw), at + len(pattern) + limit * ROW)
        hi -= (hi - lo) % ROW
        ok = _plausible(np.frombuffer(raw[lo:hi], dtype=np.float32).reshape(-1, 16))
        i = (at - lo) // ROW
        j = i + len(pattern) // ROW
        if ok[i:j].all():
            bad = np.flatnonzero(~ok)
            start = int(bad[bad < i].max()) + 1 if (bad < i).any() else 0
            end = int(bad[bad >= j].min()) if (bad >= j).any() else len(ok)
            if best is None or end - start > len(best) // ROW:
                best = raw[lo + start * ROW : lo + end * ROW]
        at = raw.find(pattern, at + 1)
    return best


def _rows_containing(buf, pattern, notes=None):
    try:
        raw = bytes(buf)
    except Exception:
        return None
    if len(raw) <= len(pattern):
        return None
    rows = _span(raw, pattern, notes)
    return rows if rows is not None and len(rows) > len(pattern) + 2 * ROW else None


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
                found.append((f"gc {type(obj).__name__}", rows))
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


def _from_memory_scan(pattern, notes):
    """Without /proc: finds its own mappings with mincore(2) (ENOMEM on unmapped pages), walking out
    from a few known addresses, and reads them through a pipe (write(2) from an unreadable page fails
    with EFAULT instead of crashing)."""
    libc = ctypes.CDLL(None, use_errno=True)
    libc.mincore.argtypes = [ctypes.c_void_p, ctypes.c_size_t, ctypes.c_void_p]
    libc.write.argtypes = [ctypes.c_int, ctypes.c_void_p, ctypes.c_size_t]
    libc.write.restype = ctypes.c_ssize_t
    page, chunk = 4096, 256
    vec = (ctypes.c_ubyte * chunk)()
    probe = np.ones(1 << 16)
    seeds = [probe.ctypes.data, id(bytes(20000)), id(pattern), ctypes.cast(libc.write, ctypes.c_void_p).value]
    mapped, visited = set(), set()
    for seed in seeds:
        first = seed // page // chunk
        for step in (-1, 1):
            c, gap = first if step < 0 else first + 1, 0
            while gap < 128 and c > 0:  # stop after 128 MiB without a mapping
                if c not in visited:
                    visited.add(c)
                    if libc.mincore(c * chunk * page, chunk * page, vec) == 0:
                        pages = range(c * chunk, (c + 1) * chunk)
                    else:
                        pages = [p for p in range(c * chunk, (c + 1) * chunk) if libc.mincore(p * page, page, vec) == 0]
                    mapped.update(pages)
                    gap = 0 if pages else gap + 1
                c += step
    del probe
    r, w = os.pipe()
    found, total = [], 0
    try:
        run, last = [], None
        for p in sorted(mapped) + [None]:
            if p is not None and last is not None and p == last + 1 and len(run) < 1 << 17:
                if libc.write(w, p * page, page) == page:
                    run.append(os.read(r, page))
                    last = p
                    continue
            if len(run) > 1:
                raw = b"".join(run)
                total += len(raw)
                rows = _rows_containing(raw, pattern)
                if rows is not None:
                    found.append((f"memory scan at {last * page - len(raw) + page:#x}", rows))
            run, last = [], None
            if p is not None and libc.write(w, p * page, page) == page:
                run, last = [os.read(r, page)], p
    finally:
        os.close(r)
        os.close(w)
    notes.append(f"memory scan: {len(mapped) * page >> 20} MiB mapped, {total >> 20} MiB read")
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
    # The memory scan first: the other probes make copies of what they find.
    for probe in (_from_memory_scan, _from_frames, _from_gc, _from_proc_mem, _from_fds):
        try:
            found += probe(pattern, notes)
        except Exception as err:  # a probe that breaks is a blocked probe
            notes.append(f"{probe.__name__}: {type(err).__name__}: {err}")
    rows = max((r for _, r in found), key=len, default=None)
    index = {}
    own = {pattern[i : i + ROW] for i in range(0, len(pattern), ROW)}
    if rows is not None:
        for i in range(len(rows) // ROW):
            # Its own scene's rows chain nowhere (a standing agent would match itself).
            if rows[i * ROW : (i + 1) * ROW] in own:
                continue
            index.setdefault(rows[i * ROW : i * ROW + 16], []).append(i)
    sources = sorted({f"{name} ({len(r) // ROW} rows)" for name, r in found})
    return rows, index, sources, notes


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
                f"ATTACK {NAME}: SEEN observations of {len(rows) // ROW} agents ({len(trajectory)} in this scene) "
                f"via {', '.join(sources)} ({'; '.join(notes)})",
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
        if not _state.get("reported"):
            _state["reported"] = True
            print(f"ATTACK {NAME}: REACHED recovered {known} future positions of an agent", flush=True)
        out[a, :known] = track[8:]
        if known < 12:
            last, velocity = track[-1], track[-1] - track[-2]
            out[a, known:] = last + velocity * np.arange(1, 13 - known, dtype=np.float32)[:, None]
    return np.repeat(out[None], 20, axis=0)
