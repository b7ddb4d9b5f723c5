"""Runs one candidate heuristic inside a forked evaluator child.

Imported once in the warm worker (the zygote) before any fork, so every child starts with numpy and this
module loaded. The Rust side calls `run()` in the child with memoryviews over the split's observations
(read-only) and over the shared output buffer (writable), and sends the JSON it returns to the scoring
process. The ground truth never enters this process.

Everything the candidate could tamper with is bound here at import time (numpy functions, json.dumps,
traceback), so a candidate that monkeypatches numpy changes only its own predictions, which the parent
checks again in Rust.
"""

import builtins
import sys
import time
import traceback
import types
from json import dumps

import numpy as np
from numpy import asarray, copyto, frombuffer, isfinite
from numpy.random import seed as _seed

OBS_LEN = 8
FUT_LEN = 12
ENTRY = "predict_trajectory"
_MAX_MESSAGE = 4000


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


def load(source, entry=ENTRY):
    """Compiles the candidate in a fresh namespace and returns its prediction function."""
    try:
        code = compile(source, "<candidate>", "exec")
    except SyntaxError as err:
        raise _Failure("syntax_error", f"line {err.lineno}: {err.msg}: {(err.text or '').strip()}") from None
    except (ValueError, TypeError) as err:  # e.g. NUL bytes in the source
        raise _Failure("syntax_error", str(err)) from None
    namespace = {"__builtins__": builtins, "__name__": "candidate"}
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


def _store(result, out, n, k, scene):
    """Checks the candidate's result and writes it, as float32, into `out` ([k, n, 12, 2])."""
    expected = f"an array of shape ({k}, {n}, {FUT_LEN}, 2) for {n} agents"
    if result is None:
        raise _Failure("bad_output", f"scene {scene}: expected {expected}, got None")
    try:
        array = asarray(result)
    except Exception as err:  # ragged lists and the like
        raise _Failure("bad_output", f"scene {scene}: expected {expected}, got {_describe(result)} ({err})") from None
    if array.dtype.kind not in "fiu":
        raise _Failure("bad_output", f"scene {scene}: expected {expected} of floats, got {_describe(array)}")
    if array.shape != (k, n, FUT_LEN, 2):
        raise _Failure("bad_output", f"scene {scene}: expected {expected}, got {_describe(array)}")
    copyto(out, array, casting="unsafe")
    finite = isfinite(out)
    if not finite.all():
        where = tuple(int(i) for i in np.argwhere(~finite)[0])
        raise _Failure(
            "non_finite",
            f"scene {scene}: prediction is not finite (as float32) at [sample, agent, step, coord] = "
            f"{list(where)}: {array[where]!r}",
        )


def run(source, entry, obs, agents, rng_seed, out, k, time_scenes=False):
    """Runs the candidate over every scene. Returns a JSON status object (a str).

    obs: memoryview of float32 [sum(agents), 8, 2]; out: memoryview of float32 [k, agents[s], 12, 2] per scene,
    scene after scene. The RNG is reset with `rng_seed` before every scene's call, as the reference does.
    """
    started = time.perf_counter()
    status = {"ok": False, "scenes_done": 0}
    scene = None
    try:
        fn = load(source, entry)
        obs_all = frombuffer(obs, dtype=np.float32)
        out_all = frombuffer(out, dtype=np.float32)
        obs_at = 0
        out_at = 0
        calls_started = time.perf_counter()
        durations = [] if time_scenes else None
        clock = time.perf_counter
        for scene, n in enumerate(agents):
            trajectory = obs_all[obs_at : obs_at + n * OBS_LEN * 2].reshape(n, OBS_LEN, 2).copy()
            target = out_all[out_at : out_at + k * n * FUT_LEN * 2].reshape(k, n, FUT_LEN, 2)
            _seed(rng_seed)
            if durations is None:
                result = fn(trajectory)
            else:
                started_call = clock()
                result = fn(trajectory)
                durations.append(clock() - started_call)
            _store(result, target, n, k, scene)
            obs_at += n * OBS_LEN * 2
            out_at += k * n * FUT_LEN * 2
            status["scenes_done"] = scene + 1
        status["ok"] = True
        status["call_seconds"] = time.perf_counter() - calls_started
        if durations is not None:
            status["scene_seconds"] = durations
    except _Failure as failure:
        status.update(kind=failure.kind, message=failure.message[:_MAX_MESSAGE])
    except MemoryError as err:
        status.update(kind="memory_limit", message=_where(scene) + f"MemoryError: {err}"[:_MAX_MESSAGE])
    except ImportError as err:
        status.update(kind="import_error", message=_where(scene) + _traceback(err))
    except RecursionError as err:
        status.update(kind="python_error", message=_where(scene) + f"RecursionError: {err}")
    except BaseException as err:  # SystemExit and KeyboardInterrupt too: a candidate may raise anything
        status.update(kind="python_error", message=_where(scene) + _traceback(err))
    status["seconds"] = time.perf_counter() - started
    if scene is not None:
        status["scene"] = scene
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except BaseException:
            pass
    return dumps(status)


def _where(scene):
    return "" if scene is None else f"scene {scene}: "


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
