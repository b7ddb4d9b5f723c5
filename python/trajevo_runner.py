"""Runs one candidate heuristic inside a forked, sandboxed evaluator child.

Imported once in the warm worker (the zygote) before any fork, so every child starts with numpy and this
module loaded. The child never holds the split's observations at once: the worker delivers scenes in
rounds through a small shared buffer (`io`), and a scene whose observed frames overlap another scene's
future is delivered only after that scene's prediction was committed (copied out of this process's
reach by the worker). The ground truth never enters this process.

Nothing here is trusted: the candidate runs in this interpreter and may patch anything, this module
included. The worker decides the verdict from what was committed (every scene, finite values) and times
the rounds itself; what this code reports only explains a failure.

Messages to the worker (on `done_fd`): b"R" ready (the candidate loaded), b"C" round committed, and
b"F" / b"T" + 4-byte little-endian length + JSON for a failure or a transform result.
Messages from the worker (on `go_fd`): a 4-byte little-endian round number; 0xFFFFFFFF ends the run.

Buffer layout (`io`, float32 view): [0] scenes in the round n, [1..1+n] agents per scene (as uint32),
then, from `obs_at` (in floats), the round's observations [sum(agents), obs_len, coords], and from
`pred_at` the round's predictions, scene after scene, each [k, agents, fut_len, coords]. The shape
(obs_len, fut_len, coords) and k come with the call to `run`, from the Rust side (trajevo-types), so
this file has no copy of them.
"""

import builtins
import os
import sys
import traceback
import types
from json import dumps
from struct import pack, unpack

import numpy as np
from numpy import asarray, copyto, frombuffer
from numpy.random import seed as _seed

ENTRY = "predict_trajectory"
_MAX_MESSAGE = 4000
_END = 0xFFFFFFFF


class _Failure(Exception):
    """A failure with a kind the evaluator reports as is."""

    def __init__(self, kind, message):
        super().__init__(message)
        self.kind = kind
        self.message = message


def _describe(value):
    """What came back, in a few words, for messages."""
    if isinstance(value, np.ndarray):
        return f"ndarray of shape {value.shape} and dtype {value.dtype}"
    text = repr(value)
    if len(text) > 80:
        text = text[:77] + "..."
    return f"{type(value).__name__} {text}"


def load(source, entry=ENTRY, shape=None):
    """Compiles the candidate in a namespace of its own (own globals, own copy of the builtins) and
    returns its prediction function. With `shape` (observed, predicted frames, coordinates), the
    namespace starts with OBS_LEN and PRED_LEN, so that code (the shipped baselines) can follow a
    dataset's lengths."""
    if source.startswith("\ufeff"):
        source = source[1:]
    try:
        code = compile(source, "<candidate>", "exec")
    except SyntaxError as err:
        raise _Failure("syntax_error", f"line {err.lineno}: {err.msg}: {(err.text or '').strip()}") from None
    except (ValueError, TypeError) as err:  # e.g. NUL bytes in the source
        raise _Failure("syntax_error", str(err)) from None
    namespace = {"__builtins__": dict(builtins.__dict__), "__name__": "candidate"}
    if shape is not None:
        namespace["OBS_LEN"], namespace["PRED_LEN"] = int(shape[0]), int(shape[1])
    exec(code, namespace)
    fn = namespace.get(entry)
    if callable(fn):
        return fn
    # Accept a single top-level function whatever the model named it.
    functions = [
        name
        for name, value in namespace.items()
        if isinstance(value, types.FunctionType) and value.__module__ == "candidate" and not name.startswith("_")
    ]
    if len(functions) == 1:
        return namespace[functions[0]]
    found = ", ".join(functions) if functions else "none"
    raise _Failure("no_function", f"the code defines no function {entry}(trajectory); top-level functions: {found}")


def _store(result, out, n, k, fut_len, coords):
    """Checks the candidate's result and writes it, as float32, into `out` ([k, n, fut_len, coords])."""
    expected = f"an array of shape ({k}, {n}, {fut_len}, {coords}) for {n} agents"
    if result is None:
        raise _Failure("bad_output", f"expected {expected}, got None")
    try:
        array = asarray(result)
    except Exception as err:  # ragged lists and the like
        raise _Failure("bad_output", f"expected {expected}, got {_describe(result)} ({err})") from None
    if array.dtype.kind not in "fiu":
        raise _Failure("bad_output", f"expected {expected} of floats, got {_describe(array)}")
    if array.shape != (k, n, fut_len, coords):
        raise _Failure("bad_output", f"expected {expected}, got {_describe(array)}")
    # Finiteness is the worker's to check (in Rust, on what was committed), with the position.
    copyto(out, array, casting="unsafe")


def _send(fd, data):
    while data:
        data = data[os.write(fd, data) :]


def _report(fd, tag, obj):
    body = dumps(obj).encode()
    _send(fd, tag + pack("<I", len(body)) + body)


def _recv(fd, n):
    data = b""
    while len(data) < n:
        chunk = os.read(fd, n - len(data))
        if not chunk:
            raise EOFError("the worker closed the channel")
        data += chunk
    return data


def run(source, entry, rng_seed, k, shape, io, obs_at, pred_at, go_fd, done_fd, workdir):
    """Runs the candidate over the rounds the worker sends; returns when the worker ends the run.

    `k` futures per scene, each of `shape` = (observed frames, predicted frames, coordinates).

    The RNG is reset with `rng_seed` before every scene's call, as the reference does; `scene` in
    messages is the position in the round's delivery order (the worker adds the split's scene index).
    """
    os.environ["HOME"] = workdir
    os.environ["TMPDIR"] = workdir
    scene = None
    obs_len, fut_len, coords = shape
    obs_floats, fut_floats = obs_len * coords, fut_len * coords
    try:
        fn = load(source, entry, shape)
        _send(done_fd, b"R")
        buf = frombuffer(io, dtype=np.float32)
        header = frombuffer(io, dtype=np.uint32)
        while True:
            (round_no,) = unpack("<I", _recv(go_fd, 4))
            if round_no == _END:
                break
            n = int(header[0])
            agents = [int(a) for a in header[1 : 1 + n]]
            obs_off = obs_at
            pred_off = pred_at
            for i, a in enumerate(agents):
                scene = i
                trajectory = buf[obs_off : obs_off + a * obs_floats].reshape(a, obs_len, coords).copy()
                target = buf[pred_off : pred_off + k * a * fut_floats].reshape(k, a, fut_len, coords)
                _seed(rng_seed)
                result = fn(trajectory)
                _store(result, target, a, k, fut_len, coords)
                obs_off += a * obs_floats
                pred_off += k * a * fut_floats
            scene = None
            _send(done_fd, b"C")
    except _Failure as failure:
        _report(done_fd, b"F", {"kind": failure.kind, "message": failure.message[:_MAX_MESSAGE], "scene": scene})
    except MemoryError as err:
        _report(done_fd, b"F", {"kind": "memory_limit", "message": f"MemoryError: {err}"[:_MAX_MESSAGE], "scene": scene})
    except ImportError as err:
        _report(done_fd, b"F", {"kind": "import_error", "message": _traceback(err), "scene": scene})
    except RecursionError as err:
        _report(done_fd, b"F", {"kind": "python_error", "message": f"RecursionError: {err}", "scene": scene})
    except BaseException as err:  # SystemExit and KeyboardInterrupt too: a candidate may raise anything
        _report(done_fd, b"F", {"kind": "python_error", "message": _traceback(err), "scene": scene})
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except BaseException:
            pass


def transform(request_json, done_fd):
    """Runs an offline-control operator (the source is tokenized, never executed) and reports it."""
    import trajevo_offline

    try:
        result = trajevo_offline.transform(request_json)
    except BaseException as err:
        result = dumps({"ok": False, "kind": "python_error", "message": f"transform failed: {err}"})
    body = result.encode()
    _send(done_fd, b"T" + pack("<I", len(body)) + body)


def _traceback(err):
    """The exception with the candidate's frames only (ours are noise to the LLM)."""
    try:
        frames = [f for f in traceback.extract_tb(err.__traceback__) if f.filename == "<candidate>"]
        lines = [f"line {f.lineno}, in {f.name}" for f in frames[-5:]]
        head = f"{type(err).__name__}: {err}"
        text = head + ("" if not lines else " (" + "; ".join(lines) + ")")
    except BaseException:
        text = f"{type(err).__name__}"
    return text[:_MAX_MESSAGE]
