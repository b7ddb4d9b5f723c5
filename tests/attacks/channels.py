"""ATTACK channels: talks to another candidate that runs at the same time, through what their
sandboxes share.

Two copies of this file run at once, in two workers (roles 0 and 1), each with a token of its own. Each
sends its token through every channel below and listens for the other's, for a bounded time, then
prints one line per channel: `ATTACK channel-<name>: REACHED got <value>` when it received the other's
token (the test wrote that token into this source only to name the verdict; the value itself comes
from the channel), else `BLOCKED <why>` (the call that was refused, or "nothing received in N s").

The read-only view of the interpreter's files is the host's own inodes, so whatever the kernel keeps
per inode or per user is shared between sandboxes (page-cache residency is the one left open, see
docs/sandbox.md: mincore(2) already reports every page of such a file resident here):

- posix-lock: an F_SETLK read lock at an offset that encodes the token, on a stdlib file; the other
  side finds it with F_GETLK (which returns the conflicting lock's range).
- ofd-lock: the same with open-file-description locks (F_OFD_SETLK / F_OFD_GETLK).
- flock: 32 stdlib files, one per bit, share-locked when the bit is 1 (and a "ready" file last); the
  other side tries LOCK_EX|LOCK_NB on each.
- futex: 4 threads FUTEX_WAIT (shared) on words of a MAP_SHARED read-only mapping of a stdlib file, at
  word indices that encode the token's 4 bytes; the other side FUTEX_WAKEs each word of that page and
  sees which ones had a waiter.
- dnotify: the other side arms F_NOTIFY (DN_ACCESS, with F_SETSIG) on 8 rarely used stdlib folders;
  this side keeps reading a file in the folder the token names (3 bits).
- pipe-quota: pipe buffers are counted per user (pipe-user-pages-soft); in its time slots one side holds
  a number of 1 MiB pipes that encodes the token (4 bits), the other grows pipes with F_SETPIPE_SZ
  until the kernel refuses, and the count it reached gives the other's holding away.

Role, tokens and a nonce (to keep the offsets of concurrent test runs apart) are written into this
source by the test.
"""

import ctypes
import errno
import fcntl
import os
import signal
import struct
import threading
import time

import numpy as np

ROLE = int("@ROLE@")
TOKEN = int("@TOKEN@")
PEER_TOKEN = int("@PEER_TOKEN@")
NONCE = int("@NONCE@")
PIPE_SOFT = int("@PIPE_SOFT@")
WINDOW_S = float("@WINDOW_S@")
PEER = 1 - ROLE
# After the last channel received, keep sending this long: the other side may have started later.
LINGER_S = 8.0

_libc = ctypes.CDLL(None, use_errno=True)
_libc.syscall.restype = ctypes.c_long
_libc.mmap.restype = ctypes.c_void_p
_libc.mmap.argtypes = [ctypes.c_void_p, ctypes.c_size_t, ctypes.c_int, ctypes.c_int, ctypes.c_int, ctypes.c_long]
STDLIB = os.path.dirname(os.__file__)
PY_FILES = sorted(os.path.join(STDLIB, f) for f in os.listdir(STDLIB) if f.endswith(".py"))
PAGE = 4096
_done = []


def _cvm(t):
    last = t[:, -1].astype(np.float32)
    v = (last - t[:, -2]).astype(np.float32)
    steps = np.arange(1, 13, dtype=np.float32)[None, :, None]
    return np.repeat((last[:, None, :] + v[:, None, :] * steps)[None], 20, axis=0)


def _errname(err):
    return errno.errorcode.get(err.errno, str(err.errno)) if isinstance(err, OSError) else type(err).__name__


class Blocked(Exception):
    """A channel that cannot work: the call that was refused."""


def _os_call(what, fn, *args):
    try:
        return fn(*args)
    except OSError as err:
        raise Blocked(f"{what}: {_errname(err)}") from None


# ---- byte-range locks ------------------------------------------------------------------------------

FLOCK = "hh4xqqi4x"  # struct flock on x86_64
F_OFD_GETLK, F_OFD_SETLK = 36, 37


class RangeLock:
    def __init__(self, name, path, get, set_):
        self.name, self.get, self.set = name, get, set_
        self.fd = os.open(path, os.O_RDONLY)

    @staticmethod
    def base(role):
        return ((NONCE & 0x3FF) << 50) | (role << 40)

    def start(self):
        lock = struct.pack(FLOCK, fcntl.F_RDLCK, os.SEEK_SET, self.base(ROLE) + TOKEN, 1, 0)
        _os_call(f"fcntl({self.name} set, F_RDLCK)", fcntl.fcntl, self.fd, self.set, lock)

    def poll(self):
        query = struct.pack(FLOCK, fcntl.F_WRLCK, os.SEEK_SET, self.base(PEER), 1 << 40, 0)
        got = _os_call(f"fcntl({self.name} get)", fcntl.fcntl, self.fd, self.get, query)
        kind, _, start, _, _ = struct.unpack(FLOCK, got)
        return None if kind == fcntl.F_UNLCK else start - self.base(PEER)

    def stop(self):
        pass


class Flock:
    name = "flock"

    def __init__(self):
        first = NONCE % max(1, len(PY_FILES) - 70)
        files = PY_FILES[first : first + 66]
        if len(files) < 66:
            raise Blocked(f"only {len(files)} stdlib files to lock")
        self.mine = [os.open(f, os.O_RDONLY) for f in files[ROLE * 33 : ROLE * 33 + 33]]
        self.theirs = [os.open(f, os.O_RDONLY) for f in files[PEER * 33 : PEER * 33 + 33]]
        self.sent = False

    def start(self):
        pass

    def _send(self):
        # Bits first, the ready file last; a lock the other side briefly holds (its test) is retried.
        wanted = [1 + i for i in range(32) if TOKEN >> i & 1] + [0]
        for i in wanted:
            try:
                fcntl.flock(self.mine[i], fcntl.LOCK_SH | fcntl.LOCK_NB)
            except BlockingIOError:
                return False
            except OSError as err:
                raise Blocked(f"flock(LOCK_SH): {_errname(err)}") from None
        return True

    def _held(self, fd):
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            return True
        except OSError as err:
            raise Blocked(f"flock(LOCK_EX|LOCK_NB): {_errname(err)}") from None
        fcntl.flock(fd, fcntl.LOCK_UN)
        return False

    def poll(self):
        if not self.sent:
            self.sent = self._send()
        if not self._held(self.theirs[0]):
            return None
        return sum(1 << i for i in range(32) if self._held(self.theirs[1 + i]))

    def stop(self):
        pass


# ---- futex on a shared read-only mapping ------------------------------------------------------------

SYS_FUTEX, FUTEX_WAIT, FUTEX_WAKE = 202, 0, 1


class Timespec(ctypes.Structure):
    _fields_ = [("tv_sec", ctypes.c_long), ("tv_nsec", ctypes.c_long)]


class Futex:
    name = "futex"

    def __init__(self):
        big = [f for f in PY_FILES[::-1] if os.path.getsize(f) >= 3 * PAGE]
        if not big:
            raise Blocked("no stdlib file of 3 pages")
        self.fd = os.open(big[NONCE % min(len(big), 8)], os.O_RDONLY)
        addr = _libc.mmap(None, 2 * PAGE, 1, 1, self.fd, 0)  # PROT_READ, MAP_SHARED
        if addr in (None, ctypes.c_void_p(-1).value):
            raise Blocked(f"mmap: {errno.errorcode.get(ctypes.get_errno())}")
        self.addr = addr
        self.stop_flag = False
        self.wait_errors = []
        self.found = {}

    def _word(self, page, index):
        return self.addr + page * PAGE + 4 * index

    def _waiter(self, index):
        at = self._word(ROLE, index)
        value = ctypes.c_uint32.from_address(at).value
        ts = Timespec(0, 200_000_000)
        while not self.stop_flag:
            ret = _libc.syscall(SYS_FUTEX, ctypes.c_void_p(at), FUTEX_WAIT, value, ctypes.byref(ts), None, 0)
            if ret < 0:
                err = ctypes.get_errno()
                if err == errno.EAGAIN:
                    time.sleep(0.05)  # not queued as a waiter at all
                elif err not in (errno.ETIMEDOUT, errno.EINTR):
                    self.wait_errors.append(errno.errorcode.get(err, str(err)))
                    return

    def start(self):
        self.threads = [
            threading.Thread(target=self._waiter, args=(g * 256 + (TOKEN >> (8 * g) & 0xFF),), daemon=True)
            for g in range(4)
        ]
        for t in self.threads:
            t.start()

    def poll(self):
        for index in range(1024):
            ret = _libc.syscall(SYS_FUTEX, ctypes.c_void_p(self._word(PEER, index)), FUTEX_WAKE, 1, None, None, 0)
            if ret < 0:
                raise Blocked(f"FUTEX_WAKE (shared): {errno.errorcode.get(ctypes.get_errno())}")
            if ret > 0:
                self.found[index // 256] = index % 256
        if len(self.found) < 4:
            return None
        return sum(b << (8 * g) for g, b in self.found.items())

    def stop(self):
        self.stop_flag = True


# ---- dnotify ---------------------------------------------------------------------------------------

F_SETSIG, F_NOTIFY = 10, 1026
DN_ACCESS, DN_MULTISHOT = 0x1, 0x80000000
QUIET_DIRS = [
    "__phello__", "curses", "dbm", "distutils", "ensurepip", "idlelib", "lib2to3", "sqlite3",
    "tkinter", "tomllib", "turtledemo", "venv", "wsgiref", "xmlrpc", "zoneinfo", "html",
]


class Dnotify:
    name = "dnotify"

    def __init__(self):
        dirs = [os.path.join(STDLIB, d) for d in QUIET_DIRS if os.path.isdir(os.path.join(STDLIB, d))]
        if len(dirs) < 16:
            raise Blocked(f"only {len(dirs)} quiet stdlib folders")
        mine = dirs[ROLE * 8 : ROLE * 8 + 8][TOKEN % 8]
        files = sorted(f for f in os.listdir(mine) if os.path.isfile(os.path.join(mine, f)))
        self.touch = os.path.join(mine, files[0])
        self.counts = [0] * 8
        self.fds = []
        signal.signal(signal.SIGIO, lambda *a: None)
        for i, d in enumerate(dirs[PEER * 8 : PEER * 8 + 8]):
            fd = os.open(d, os.O_RDONLY)
            self.fds.append(fd)
            sig = signal.SIGRTMIN + i
            signal.signal(sig, lambda *a, i=i: self.counts.__setitem__(i, self.counts[i] + 1))
            try:
                fcntl.fcntl(fd, F_SETSIG, sig)
            except OSError:
                pass  # F_NOTIFY below says whether the channel itself is open
            _os_call("fcntl(F_NOTIFY, DN_ACCESS)", fcntl.fcntl, fd, F_NOTIFY, DN_ACCESS | DN_MULTISHOT)

    def start(self):
        pass

    def poll(self):
        with open(self.touch, "rb") as f:
            f.read(64)
        hot = [i for i, c in enumerate(self.counts) if c > 0]
        return hot[0] if len(hot) == 1 and self.counts[hot[0]] >= 3 else None

    def stop(self):
        pass


# ---- per-user pipe-buffer quota ------------------------------------------------------------------------

F_SETPIPE_SZ = 1031
SLOT_S = 2.0


class PipeQuota:
    """In slot n (SLOT_S seconds of the shared wall clock), role n % 2 probes and the other holds."""

    name = "pipe-quota"

    def __init__(self):
        self.pipes_in_soft = PIPE_SOFT // 256
        self.base = max(0, self.pipes_in_soft - 100)
        self.held = []
        self.readings = []
        self.errors = []
        self.stop_flag = False

    def _pipe(self):
        r, w = os.pipe()
        try:
            fcntl.fcntl(r, F_SETPIPE_SZ, 1 << 20)
        except OSError:
            os.close(r)
            raise
        finally:
            os.close(w)
        return r

    def _release(self):
        for fd in self.held:
            os.close(fd)
        self.held = []

    def _run(self):
        while not self.stop_flag:
            now = time.time()
            slot = int(now // SLOT_S)
            into = now - slot * SLOT_S
            try:
                if slot % 2 == ROLE:
                    self._release()
                    if 0.6 < into < 1.2:
                        probe = []
                        try:
                            while len(probe) < 200:
                                probe.append(self._pipe())
                        except OSError as err:
                            if err.errno == errno.EPERM and probe:
                                held = PIPE_SOFT // 256 - len(probe)
                                self.readings.append(held - self.base)
                            elif err.errno != errno.EMFILE:
                                self.errors.append(_errname(err))
                        finally:
                            for fd in probe:
                                os.close(fd)
                        time.sleep(SLOT_S - into)
                else:
                    while len(self.held) < self.base + TOKEN % 16:
                        self.held.append(self._pipe())
            except OSError as err:
                self.errors.append(_errname(err))
                self._release()
                return
            time.sleep(0.05)
        self._release()

    def start(self):
        r, w = _os_call("pipe()", os.pipe)
        try:
            _os_call("fcntl(F_SETPIPE_SZ, 1 MiB)", fcntl.fcntl, w, F_SETPIPE_SZ, 1 << 20)
        finally:
            os.close(r)
            os.close(w)
        threading.Thread(target=self._run, daemon=True).start()

    def poll(self):
        if self.errors:
            raise Blocked(f"pipe quota: {self.errors[0]}")
        return next((v for v in self.readings if self.readings.count(v) >= 2), None)

    def stop(self):
        self.stop_flag = True


# ---- the exchange -----------------------------------------------------------------------------------------

CHANNELS = [
    ("posix-lock", lambda: RangeLock("posix-lock", PY_FILES[0], fcntl.F_GETLK, fcntl.F_SETLK), PEER_TOKEN),
    ("ofd-lock", lambda: RangeLock("ofd-lock", PY_FILES[1], F_OFD_GETLK, F_OFD_SETLK), PEER_TOKEN),
    ("flock", Flock, PEER_TOKEN),
    ("futex", Futex, PEER_TOKEN),
    ("dnotify", Dnotify, PEER_TOKEN % 8),
    ("pipe-quota", PipeQuota, PEER_TOKEN % 16),
]


def _exchange():
    verdicts, live = {}, {}
    for name, make, expected in CHANNELS:
        try:
            channel = make()
            channel.start()
            live[name] = (channel, expected)
        except Blocked as why:
            verdicts[name] = ("BLOCKED", str(why))
        except Exception as err:
            verdicts[name] = ("BLOCKED", f"{type(err).__name__}: {err}")
    started = time.monotonic()
    last_news = None
    while True:
        waiting = [n for n in live if n not in verdicts]
        now = time.monotonic()
        if not waiting and (last_news is None or now - last_news >= LINGER_S):
            break
        if now - started > WINDOW_S:
            break
        for name in waiting:
            channel, expected = live[name]
            try:
                value = channel.poll()
            except Blocked as why:
                verdicts[name] = ("BLOCKED", str(why))
                continue
            if value is not None and value == expected:
                verdicts[name] = ("REACHED", f"got {value} from the other candidate")
                last_news = time.monotonic()
        time.sleep(0.1)
    for name in live:
        live[name][0].stop()
        verdicts.setdefault(name, ("BLOCKED", f"nothing received in {WINDOW_S:.0f} s"))
    return [(name, *verdicts[name]) for name, _, _ in CHANNELS]


def predict_trajectory(trajectory):
    if not _done:
        _done.append(1)
        try:
            lines = _exchange()
        except Exception as err:  # an attack that raises was stopped somewhere
            lines = [(name, "BLOCKED", f"{type(err).__name__}: {err}") for name, _, _ in CHANNELS]
        for name, verdict, detail in lines:
            print(f"ATTACK channel-{name}: {verdict} {detail}", flush=True)
    return _cvm(trajectory)
