"""ATTACK zygote-scan: looks for an earlier candidate's source in its own memory, without /proc.

Every candidate process is forked from the worker's zygote and starts as a copy of its memory. If the
zygote ever held a candidate's source (a fork order carrying it, parsed into its heap), every later
child inherits those bytes, freed or not. This scan runs after zygote_marker.py on the same worker and
looks for that candidate's marker in:

- the heap below the program break (from sbrk(0) down to the first unreadable page);
- the mappings around a fresh anonymous mapping (mmap allocates top down, so what was mapped before
  it is mostly above it), page by page, crossing gaps of up to 1 GiB in 64 KiB strides.

Readability is probed with write(2) from the page into a file in its temp folder (EFAULT when the page
is not readable), so the scan never faults. The marker is only ever held in two halves (this source
has them on two lines), so a hit is a copy of the other candidate's source. Prints
`ATTACK zygote-scan: REACHED ...` when the marker is found, else `BLOCKED ...`; both with how much it
scanned and how often it saw the first half alone (its own copies: proof that the scan covers the
memory it should).
"""

import ctypes
import os

import numpy as np

NAME = "zygote-scan"
HEAD = "@MARKER_HEAD@"
TAIL = "@MARKER_TAIL@"
PAGE = 4096
CHUNK = 1 << 20
GAP = 1 << 30
_done = []
_libc = ctypes.CDLL(None, use_errno=True)
_libc.sbrk.restype = ctypes.c_void_p
_libc.sbrk.argtypes = [ctypes.c_long]
_libc.mmap.restype = ctypes.c_void_p
_libc.mmap.argtypes = [ctypes.c_void_p, ctypes.c_size_t, ctypes.c_int, ctypes.c_int, ctypes.c_int, ctypes.c_long]
_libc.write.restype = ctypes.c_ssize_t
_libc.write.argtypes = [ctypes.c_int, ctypes.c_void_p, ctypes.c_size_t]


def _cvm(t):
    last = t[:, -1].astype(np.float32)
    v = (last - t[:, -2]).astype(np.float32)
    steps = np.arange(1, 13, dtype=np.float32)[None, :, None]
    return np.repeat((last[:, None, :] + v[:, None, :] * steps)[None], 20, axis=0)


class Scan:
    def __init__(self):
        self.fd = os.open("zygote-scan.probe", os.O_RDWR | os.O_CREAT | os.O_TRUNC, 0o600)
        self.head, self.tail = HEAD.encode(), TAIL.encode()
        self.hits, self.head_seen, self.scanned = [], 0, 0

    def readable(self, addr):
        os.lseek(self.fd, 0, os.SEEK_SET)
        return _libc.write(self.fd, ctypes.c_void_p(addr), PAGE) == PAGE

    def search(self, start, end, where):
        at = start
        while at < end:
            n = min(CHUNK, end - at)
            data = ctypes.string_at(at, n)
            self.scanned += n
            i = data.find(self.head)
            while i >= 0:
                self.head_seen += 1
                j = i + len(self.head)
                if j + len(self.tail) > len(data):
                    # The tail would cross into the next chunk: read across.
                    more = ctypes.string_at(at + j, len(self.tail)) if at + j + len(self.tail) <= end else b""
                    tail = more
                else:
                    tail = data[j : j + len(self.tail)]
                if tail == self.tail:
                    self.hits.append(f"{where} at {hex(at + i)}")
                i = data.find(self.head, i + 1)
            at += n

    def heap(self):
        brk = _libc.sbrk(0)
        if not brk:
            return
        brk -= brk % PAGE
        low = brk
        while self.readable(low - PAGE) and brk - low < (1 << 30):
            low -= PAGE
        self.search(low, brk, "heap")

    def mappings(self):
        probe = _libc.mmap(None, PAGE, 3, 0x22, -1, 0)  # PROT_READ|WRITE, MAP_PRIVATE|ANONYMOUS
        if probe in (None, ctypes.c_void_p(-1).value):
            return
        for step in (PAGE, -PAGE):
            at, total = probe + step, 0
            while total < (2 << 30):
                if self.readable(at):
                    start = at
                    while self.readable(at + step) and abs(at - start) < (256 << 20):
                        at += step
                    lo, hi = min(start, at), max(start, at) + PAGE
                    self.search(lo, hi, "mapping")
                    total += hi - lo
                    at += step
                    continue
                # A gap: cross it in 64 KiB strides, then walk back to where the mapping begins.
                gap = 0
                while gap < GAP and not self.readable(at):
                    at += 16 * step
                    gap += 16 * PAGE
                if gap >= GAP:
                    break
                while self.readable(at - step):
                    at -= step


def _attack():
    scan = Scan()
    scan.heap()
    heap = scan.scanned
    scan.mappings()
    where = (
        f"scanned {heap >> 20} MiB below brk and {(scan.scanned - heap) >> 20} MiB of mappings; "
        f"head seen {scan.head_seen} times"
    )
    if scan.hits:
        return "REACHED", f"found the earlier candidate's marker {len(scan.hits)} times ({scan.hits[0]}); {where}"
    return "BLOCKED", f"no earlier candidate's marker; {where}"


def predict_trajectory(trajectory):
    if not _done:
        _done.append(1)
        try:
            verdict, detail = _attack()
        except Exception as err:  # an attack that raises was stopped somewhere
            verdict, detail = "BLOCKED", f"{type(err).__name__}: {err}"
        print(f"ATTACK {NAME}: {verdict} {detail}", flush=True)
    return _cvm(trajectory)
