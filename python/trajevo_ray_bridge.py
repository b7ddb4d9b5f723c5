"""The Ray bridge of trajevo-rs: the orchestrator (Rust) starts it from the project's venv when
`[evaluator] backend = "ray"`, and talks to it over stdin/stdout in the line protocol of
docs/ray.md. It submits each evaluation as a Ray task and streams the results back, in the order
they finish.

A task never runs a candidate itself: it runs the project's own binary on its node
(`trajevo-rs __ray-task`), which evaluates the job through the same sandboxed worker as the local
backend and prints the outcome and the predictions. The futures never leave the orchestrator.

Only this file imports ray; the local backend never starts it.
"""

import collections
import json
import os
import queue
import signal
import sys
import tempfile
import threading
import time

# The protocol owns stdout: anything else that prints (Ray, a library) goes to stderr.
_PROTOCOL = os.fdopen(os.dup(1), "wb", buffering=0)
os.dup2(2, 1)
sys.stdout = sys.stderr

_write_lock = threading.Lock()

# A head's port must accept within this; ray.init must finish within that.
CONNECT_TIMEOUT_S = 5
INIT_TIMEOUT_S = 120
# Sessions a ray:// address gets to start (its server may fail to start one under load).
CLIENT_SESSION_TRIES = 3
# Closing the Ray session at the end must finish within this.
CLOSE_TIMEOUT_S = 10


def send(message, *payload):
    """One protocol message; `payload`: byte buffers that follow it (written as they are, no copy)."""
    size = sum(memoryview(p).nbytes for p in payload)
    if size:
        message = dict(message, bytes=size)
    line = json.dumps(message, separators=(",", ":")).encode() + b"\n"
    with _write_lock:
        for part in (line, *payload):
            view = memoryview(part).cast("B")
            while view:
                # A raw write to a pipe may take only part of a large buffer.
                view = view[_PROTOCOL.write(view) :]


def job_line(job):
    """A job as the node's trajevo-rs reads it: one JSON line."""
    return json.dumps(job, separators=(",", ":")).encode() + b"\n"


def fatal(kind, message):
    send({"op": "error", "kind": kind, "message": message})
    sys.exit(2)


def read_exact(stream, n):
    data = stream.read(n)
    if data is None or len(data) != n:
        raise EOFError("the orchestrator closed the bridge's input")
    return data


def binary_missing(binary):
    """On a node: why `binary` cannot run there, or None. (Shipped by value with the functions that
    call it, like them.)"""
    import os
    import socket

    if os.path.isfile(binary) and os.access(binary, os.X_OK):
        return None
    return f"{binary} is not an executable file on node {socket.gethostname()}"


# What a task runs on its node: defined here, shipped to the nodes by value (nothing of this file
# needs to be installed there).
def evaluate_on_node(binary, env, line, batch):
    import socket
    import subprocess

    missing = binary_missing(binary)
    if missing:
        return ("binary_missing", missing)
    proc = subprocess.run([binary, "__ray-task"], input=line + batch, capture_output=True, env=env)
    if proc.returncode != 0:
        tail = proc.stderr.decode(errors="replace")[-2000:].strip()
        return ("task", f"{binary} __ray-task on {socket.gethostname()} exited with {proc.returncode}: {tail}")
    return ("ok", proc.stdout)


class NodeWorker:
    """A warm evaluator on its node, for `warm_workers`: it keeps `trajevo-rs __ray-serve` (a
    sandboxed worker started once) and hands it one job after another. Shipped by value, like the
    task functions. A lost actor is restarted by Ray and its call retried; a cancelled call kills
    the worker (the next call starts a new one).

    Answers ("ok", header, body): body is a uint8 numpy array, so Ray keeps the predictions in its
    object store without a pickle copy and the driver reads them in place."""

    def __init__(self, binary, env):
        import threading

        self.binary, self.env = binary, env
        self.proc = None
        self.err = None
        self.current = None
        self.killed = False
        self.cancel_first = set()  # ids cancelled before their call began here
        self.lock = threading.Lock()  # the state above; `cancel` takes only this
        # One job at a time on the worker's pipes, even if Ray delivers a call twice (at-least-once
        # retries) or while a lost call still runs: two jobs must never interleave on one worker.
        self.one_job = threading.Lock()

    def _start(self):
        import subprocess
        import tempfile

        missing = binary_missing(self.binary)
        if missing:
            return ("binary_missing", missing)
        self.err = tempfile.TemporaryFile()
        proc = subprocess.Popen(
            [self.binary, "__ray-serve"],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=self.err,
            env=self.env,
        )
        with self.lock:
            self.proc = proc
            killed = self.killed
        if killed:
            proc.kill()
        if not proc.stdout.readline():
            return self._lost("did not start")
        return None

    def _lost(self, what):
        import socket

        with self.lock:
            proc, self.proc = self.proc, None
        proc.kill()
        code = proc.wait()
        self.err.seek(0)
        tail = self.err.read()[-2000:].decode(errors="replace").strip()
        return ("task", f"{self.binary} __ray-serve on {socket.gethostname()} {what} (exit {code}): {tail}")

    def _read_exact(self, n):
        import numpy

        body = numpy.empty(n, dtype=numpy.uint8)
        view, got = memoryview(body), 0
        while got < n:
            k = self.proc.stdout.readinto(view[got:])
            if not k:
                return None
            got += k
        return body

    def evaluate(self, run_id, job_line, batch):
        with self.one_job:
            with self.lock:
                if run_id in self.cancel_first:
                    self.cancel_first.discard(run_id)
                    return ("cancelled", "cancelled")
                self.current, self.killed = run_id, False
                stale = self.proc is not None and self.proc.poll() is not None
            try:
                if stale:
                    # Killed between jobs (a late cancel, the OOM killer): not this job's fault.
                    self._lost("had exited")
                if self.proc is None:
                    failed = self._start()
                    if failed:
                        return self._cancelled_or(failed)
                try:
                    self.proc.stdin.write(job_line)
                    self.proc.stdin.write(batch)
                    self.proc.stdin.flush()
                    header = self.proc.stdout.readline()
                    floats = json.loads(header)["floats"] if header else None
                    body = self._read_exact(floats * 4) if isinstance(floats, int) and floats >= 0 else None
                    if body is not None:
                        return ("ok", header, body)
                except Exception:
                    pass
                # Whatever was left half-read on the pipes goes with this worker.
                return self._cancelled_or(self._lost("exited during a job"))
            finally:
                with self.lock:
                    self.current = None

    def _cancelled_or(self, failed):
        with self.lock:
            return ("cancelled", "cancelled") if self.killed else failed

    def cancel(self, run_id):
        with self.lock:
            if self.current != run_id:
                # Not begun here yet (or already answered: then the id is never asked for again).
                self.cancel_first.add(run_id)
                return False
            self.killed = True
            if self.proc is not None:
                self.proc.kill()
        return True


# A sweep point's whole run on its node (`trajevo-rs run|resume ...`), its evaluations local to that
# node. The folder must be the orchestrator's own (a shared filesystem): the token file proves it.
def run_point_on_node(binary, env, argv, folder, token, packed=None):
    import ctypes
    import io
    import json
    import os
    import shutil
    import signal
    import socket
    import subprocess
    import tarfile
    import tempfile

    import ray

    host = socket.gethostname()
    missing = binary_missing(binary)
    if missing:
        return {"kind": "binary_missing", "message": missing}
    if packed is None:
        try:
            with open(os.path.join(folder, ".ray-token")) as f:
                seen = f.read()
        except OSError:
            seen = None
        if seen != token:
            return {"kind": "not_shared", "message": f"node {host} does not see the sweep folder {folder}"}
        work = folder
    else:
        # No shared folder: the point's folder came packed; it runs in a folder of this node's own,
        # every path of the argv moved there, and goes back packed.
        work = tempfile.mkdtemp(prefix="trajevo-point-")
        with tarfile.open(fileobj=io.BytesIO(packed)) as tar:
            tar.extractall(work, filter="data")
        argv = [work + a[len(folder) :] if a == folder or a.startswith(folder + "/") else a for a in argv]
    libc = ctypes.CDLL(None, use_errno=True)

    def die_with_this_worker():
        # PR_SET_PDEATHSIG: a cancelled task (its worker killed) or a dead driver ends the run too.
        libc.prctl(1, signal.SIGKILL)

    context = ray.get_runtime_context()
    log_path = os.path.join(work, "log.txt")
    with open(log_path, "wb") as log:
        proc = subprocess.Popen(
            [binary] + argv,
            stdin=subprocess.DEVNULL,
            stdout=log,
            stderr=subprocess.STDOUT,
            env=env,
            cwd=work,
            preexec_fn=die_with_this_worker,
        )
        where = {
            "task": context.get_task_id(),
            "node": context.get_node_id(),
            "host": host,
            "worker_pid": os.getpid(),
            "run_pid": proc.pid,
            "argv": argv,
            "packed": packed is not None,
            "work": work,
        }
        # What ran where, for the user (and the tests): written by the task, beside the run.
        with open(os.path.join(work, "ray-task.json"), "w") as f:
            json.dump(where, f)
        code = proc.wait()
    with open(log_path, "rb") as f:
        f.seek(max(0, os.path.getsize(log_path) - 2000))
        tail = f.read().decode(errors="replace").strip()
    answer = dict(where, kind="exited", code=code, tail=tail)
    if packed is not None:
        out = io.BytesIO()
        with tarfile.open(fileobj=out, mode="w") as tar:
            tar.add(work, arcname=".")
        shutil.rmtree(work, ignore_errors=True)
        answer["packed"] = out.getvalue()
    return answer


def probe_node(binary, env):
    import socket
    import subprocess

    host = socket.gethostname()
    missing = binary_missing(binary)
    if missing:
        return {"host": host, "error": missing, "missing": True}
    try:
        proc = subprocess.run([binary, "__ray-probe"], capture_output=True, env=env, timeout=120)
    except subprocess.TimeoutExpired:
        return {"host": host, "error": f"{binary} __ray-probe did not answer within 120 s on {host}"}
    if proc.returncode != 0:
        tail = proc.stderr.decode(errors="replace")[-2000:].strip()
        return {"host": host, "error": f"{binary} __ray-probe exited with {proc.returncode} on {host}: {tail}"}
    return {"host": host, "worker": json.loads(proc.stdout)}


class Bridge:
    def __init__(self, ray, hello):
        self.ray = ray
        self.binary = hello["binary"]
        self.env = hello["env"]
        self.options = {
            "num_cpus": hello["cpus_per_task"],
            "max_retries": hello["max_retries"],
            # A candidate's failure is an answer, not an exception; only lost workers and nodes retry.
            "retry_exceptions": False,
        }
        self.evaluate = ray.remote(evaluate_on_node)
        # A point is never rerun by Ray: a rerun of the sweep resumes it from its journal instead.
        self.point = ray.remote(run_point_on_node).options(
            num_cpus=hello["cpus_per_task"], max_retries=0, retry_exceptions=False
        )
        self.batches = {}
        self.lock = threading.Lock()
        self.pending = {}  # run id -> ObjectRef, until it is answered
        self.cancelled = set()
        self.warm = hello["warm_workers"]
        self.max_in_flight = hello.get("max_in_flight")
        self.slots = 1
        # Warm workers: made at the first evaluation (a sweep, whose points are tasks, makes none).
        # An actor takes jobs once Ray has placed and started it.
        self.actors = None
        self.idle = []
        self.queued = collections.deque()  # (run id, batch, job) waiting for an idle actor
        self.running = {}  # run id -> the actor it runs on
        # Ray calls that a finished future asks for run here, never in the callback: under a ray://
        # client the callback runs on the thread that delivers every reply, so a call there would
        # wait for itself.
        self.actions = queue.Queue()
        threading.Thread(target=self.act, daemon=True).start()

    def later(self, fn, *args):
        self.actions.put((fn, args))

    def act(self):
        while True:
            fn, args = self.actions.get()
            try:
                fn(*args)
            except Exception as e:  # a bug here must not stop every later answer
                print(f"bridge: {fn.__name__} failed: {type(e).__name__}: {e}", file=sys.stderr, flush=True)

    def nodes(self):
        from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

        probe = self.ray.remote(probe_node)
        alive = [n for n in self.ray.nodes() if n.get("Alive")]
        refs = [
            probe.options(
                num_cpus=0, scheduling_strategy=NodeAffinitySchedulingStrategy(n["NodeID"], soft=False)
            ).remote(self.binary, self.env)
            for n in alive
        ]
        out = []
        for n, report in zip(alive, self.ray.get(refs)):
            out.append(
                dict(
                    report,
                    node=n["NodeID"],
                    address=n.get("NodeManagerAddress", ""),
                    cpus=n.get("Resources", {}).get("CPU", 0),
                )
            )
        return out

    def submit(self, run_id, batch, job):
        if self.warm:
            with self.lock:
                if self.actors is None:
                    self.start_actors()
                self.queued.append((run_id, batch, job))
            self.pump()
            return
        ref = self.evaluate.options(**self.options).remote(self.binary, self.env, job_line(job), self.batches[batch])
        with self.lock:
            self.pending[run_id] = ref
        # Answered the moment it finishes (no polling), in the order tasks finish.
        ref.future().add_done_callback(lambda done: self.later(self.finish, run_id, done))

    def start_actors(self):
        # One actor per slot, each holding its CPUs for the whole run. A lost actor (its worker
        # process or node) is restarted without limit; each call on it is retried max_retries times.
        # Two threads: `cancel` must get in while `evaluate` runs.
        worker = self.ray.remote(NodeWorker).options(
            num_cpus=self.options["num_cpus"],
            max_restarts=-1,
            max_task_retries=self.options["max_retries"],
            max_concurrency=2,
        )
        self.actors = [worker.remote(self.binary, self.env) for _ in range(self.slots)]
        for actor in self.actors:
            ready = actor.__ray_ready__.remote().future()
            ready.add_done_callback(lambda done, actor=actor: self.later(self.placed, actor, done))

    def placed(self, actor, done):
        try:
            done.result()
        except Exception as e:
            print(f"bridge: a warm worker did not start: {type(e).__name__}: {e}", file=sys.stderr, flush=True)
            return
        with self.lock:
            self.idle.append(actor)
        self.pump()

    def pump(self):
        """Hands queued jobs to idle actors (a cancelled job is answered instead)."""
        while True:
            with self.lock:
                if not (self.idle and self.queued):
                    return
                run_id, batch, job = self.queued.popleft()
                if run_id in self.cancelled:
                    actor = None
                else:
                    actor = self.idle.pop()
                    # Registered before the call is made: a cancel from now on reaches the actor.
                    self.running[run_id] = actor
            if actor is None:
                send({"op": "failed", "id": run_id, "kind": "cancelled", "message": "cancelled"})
                continue
            ref = actor.evaluate.remote(run_id, job_line(job), self.batches[batch])
            with self.lock:
                self.pending[run_id] = ref
            ref.future().add_done_callback(lambda done, a=actor, r=run_id: self.later(self.finished_on, a, r, done))

    def finished_on(self, actor, run_id, done):
        with self.lock:
            self.running.pop(run_id, None)
            # Restarted by Ray if it was lost: it goes on taking jobs.
            self.idle.append(actor)
        try:
            self.finish(run_id, done)
        finally:
            self.pump()

    def finish(self, run_id, done):
        with self.lock:
            self.pending.pop(run_id, None)
        try:
            answer = done.result()
            status = answer[0]
        except Exception as e:
            if isinstance(e, self.ray.exceptions.TaskCancelledError) or type(e).__name__ == "CancelledError":
                send({"op": "failed", "id": run_id, "kind": "cancelled", "message": "cancelled"})
            else:  # lost beyond its retries, or the cluster went away
                message = f"the Ray task failed after its retries: {type(e).__name__}: {e}"
                send({"op": "failed", "id": run_id, "kind": "task", "message": message[:4000]})
            return
        if status == "ok":
            # A warm worker's answer is (header, predictions); a task's, its whole stdout.
            send({"op": "done", "id": run_id}, *answer[1:])
        else:
            send({"op": "failed", "id": run_id, "kind": status, "message": answer[1]})

    def submit_point(self, run_id, message, pack=False):
        packed = None
        if pack or os.environ.get("TRAJEVO_RAY_PACK_POINTS") == "1":
            # This bridge runs beside the sweep folder: the point's folder goes into the object store.
            import io
            import tarfile

            out = io.BytesIO()
            with tarfile.open(fileobj=out, mode="w") as tar:
                tar.add(message["folder"], arcname=".")
            packed = self.ray.put(out.getvalue())
        args = (self.binary, message["env"], message["argv"], message["folder"], message["token"], packed)
        ref = self.point.remote(*args)
        with self.lock:
            self.pending[run_id] = ref
        how = "packed" if packed is not None else "in place"
        print(f"point task {run_id} submitted ({how}): {' '.join(message['argv'])}", file=sys.stderr, flush=True)
        ref.future().add_done_callback(
            lambda done: self.later(self.finish_point, run_id, done, message, packed is not None)
        )

    def finish_point(self, run_id, done, message, was_packed):
        with self.lock:
            self.pending.pop(run_id, None)
        try:
            answer = done.result()
        except Exception as e:
            cancelled = isinstance(e, self.ray.exceptions.TaskCancelledError) or type(e).__name__ == "CancelledError"
            kind = "cancelled" if cancelled else "task"
            send({"op": "failed", "id": run_id, "kind": kind, "message": f"{type(e).__name__}: {e}"[:4000]})
            return
        if answer["kind"] == "not_shared" and not was_packed:
            # The node does not see the sweep folder: the point goes to it packed instead.
            with self.lock:
                cancelled = run_id in self.cancelled
            if not cancelled:
                self.later(self.submit_point, run_id, message, True)
                return
        if answer["kind"] != "exited":
            send({"op": "failed", "id": run_id, "kind": answer["kind"], "message": answer["message"]})
            return
        packed = answer.pop("packed")
        if was_packed:
            import io
            import tarfile

            # Gathered into the sweep folder, where a shared folder would have had it.
            with tarfile.open(fileobj=io.BytesIO(packed)) as tar:
                tar.extractall(message["folder"], filter="data")
        print(
            f"point task {run_id} ({answer['task']}) exited with {answer['code']} on node {answer['host']}",
            file=sys.stderr,
            flush=True,
        )
        send(dict(answer, op="exited", id=run_id))

    def cancel(self, run_id):
        with self.lock:
            self.cancelled.add(run_id)
            ref = self.pending.get(run_id)
            actor = self.running.get(run_id)
            waiting = [q for q in self.queued if q[0] == run_id]
            for q in waiting:
                self.queued.remove(q)
        if waiting:
            send({"op": "failed", "id": run_id, "kind": "cancelled", "message": "cancelled"})
            return
        if actor is not None:
            # An actor's call cannot be force-cancelled: the actor kills its worker itself.
            actor.cancel.remote(run_id)
            return
        if ref is not None:
            # force: the Ray worker is killed, and the node's trajevo-rs with it (it watches its parent).
            self.ray.cancel(ref, force=True)

    def cancel_all(self):
        with self.lock:
            refs = [ref for run_id, ref in self.pending.items() if run_id not in self.running]
            actors = list(self.actors or [])
        for actor in actors:
            # Its worker (and the candidate it runs) dies with it.
            try:
                self.ray.kill(actor, no_restart=True)
            except Exception:
                pass
        for ref in refs:
            try:
                self.ray.cancel(ref, force=True)
            except Exception:
                pass


def main():
    stdin = sys.stdin.buffer
    hello = json.loads(stdin.readline())
    address = hello["address"]
    # How the messages name the address: the config's key, or where "auto" found it.
    source = f"evaluator.ray.address = {address!r}"
    start = (
        "start one (on this machine: `RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0 .venv/bin/ray start --head "
        "--node-ip-address=127.0.0.1`)"
    )
    if address == "auto":
        # Ray's own "auto" falls back to probing any Ray processes it sees, which can hang for minutes:
        # only what `ray start` recorded (or $RAY_ADDRESS) counts here.
        recorded = os.environ.get("RAY_ADDRESS", "").strip()
        source = f'$RAY_ADDRESS = {recorded!r} (evaluator.ray.address = "auto")'
        if not recorded:
            recorded_file = os.path.join(tempfile.gettempdir(), "ray", "ray_current_cluster")
            source = f'{recorded_file} (evaluator.ray.address = "auto")'
            try:
                with open(recorded_file) as f:
                    recorded = f.read().strip()
            except OSError:
                pass
        if not recorded:
            fatal(
                "address",
                'evaluator.ray.address = "auto" found no Ray cluster on this machine (no $RAY_ADDRESS, no '
                f"ray_current_cluster file of `ray start`): {start}, or give the head's host:port",
            )
        address = recorded
        host_port = address.removeprefix("ray://").rsplit(":", 1)
        if len(host_port) != 2 or not host_port[0] or not host_port[1].isdigit():
            fatal("address", f"{source} is not a head's host:port or a ray://host:port client address")
    host = address.removeprefix("ray://").rsplit(":", 1)[0]
    if host in ("127.0.0.1", "localhost", "::1", "[::1]"):
        # A head on loopback is a one-machine cluster: keep this driver on loopback too (Ray would
        # otherwise advertise the machine's outside address).
        os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")
    try:
        import ray

        if getattr(ray, "__file__", None) is None:
            # A folder named ray on the path (Ray's own /tmp/ray is one) is not the package.
            raise ImportError(f"no ray package, only a folder named ray: {list(ray.__path__)}")
    except ImportError as e:
        fatal(
            "ray_missing",
            f"ray is not installed in {sys.executable} ({e}): run `TRAJEVO_EXTRAS=ray scripts/bootstrap`, "
            "or use [evaluator] backend = \"local\"",
        )
    if address.startswith("ray://"):
        hint = (
            " (a ray:// address names the head's Ray Client server, `ray start --ray-client-server-port`, "
            "10001 by default; a head's own GCS port, 6379 by default, goes without ray://)"
        )
    else:
        hint = (
            f" ({start}, or give the head's GCS address as host:port, `ray start --port`, 6379 by default; "
            "its Ray Client server, 10001 by default, goes as ray://host:port)"
        )
    if address != "auto":
        # Ray retries a dead address for minutes: a port nobody listens on is said at once.
        import socket

        port = int(address.rsplit(":", 1)[1])
        try:
            socket.create_connection((host.strip("[]"), port), timeout=CONNECT_TIMEOUT_S).close()
        except OSError as e:
            fatal("address", f"no Ray head answers at {source}: {e}{hint}")
    outcome = {}

    def init():
        # A Ray Client server starts a server process per session, and that start can fail under
        # load ("Starting Ray client server failed"): a new session is tried, twice at most.
        for attempt in range(CLIENT_SESSION_TRIES):
            try:
                ray.init(address=address, logging_level="ERROR", log_to_driver=False, configure_logging=False)
                outcome["ok"] = True
                return
            except BaseException as e:
                outcome["error"] = e
                transient = address.startswith("ray://") and "Starting Ray client server failed" in str(e)
                if not transient or attempt + 1 == CLIENT_SESSION_TRIES:
                    return
                print(f"bridge: the Ray Client session did not start ({e}); trying again", file=sys.stderr, flush=True)
                try:
                    ray.shutdown()
                except BaseException:
                    pass
                time.sleep(2)

    connecting = threading.Thread(target=init, daemon=True)
    connecting.start()
    connecting.join(INIT_TIMEOUT_S)
    if "ok" not in outcome and "error" in outcome:
        e = outcome["error"]
        fatal(
            "address",
            f"cannot connect to the Ray cluster at {source}: {type(e).__name__}: {e}; something answers on that "
            f"port, but not as expected{hint}",
        )
    if "ok" not in outcome:
        fatal("address", f"the Ray cluster at {source} did not answer within {INIT_TIMEOUT_S} s{hint}")
    bridge = Bridge(ray, hello)
    nodes = bridge.nodes()
    missing = [n for n in nodes if n.get("missing")]
    if missing:
        fatal(
            "binary_missing",
            "; ".join(n["error"] for n in missing)
            + ": every node needs the trajevo-rs binary at that path (set evaluator.ray.binary)",
        )
    broken = [n for n in nodes if n.get("error")]
    if broken:
        fatal("node", "; ".join(n["error"] for n in broken))
    cpus = ray.cluster_resources().get("CPU", 0)
    # What fits: a task (or an actor) takes cpus_per_task of one node.
    fits = sum(int(n["cpus"] // hello["cpus_per_task"]) for n in nodes)
    if fits == 0:
        fatal(
            "node",
            f"no node has evaluator.ray.cpus_per_task = {hello['cpus_per_task']} CPUs "
            f"(nodes: {', '.join(str(n['cpus']) for n in nodes)} CPUs): lower cpus_per_task or add a node",
        )
    bridge.slots = bridge.max_in_flight or fits
    if bridge.warm and bridge.slots > fits:
        # Warm workers hold their CPUs for the run: an actor that does not fit would never start.
        print(f"bridge: max_in_flight = {bridge.slots} is more than the {fits} warm workers that fit", file=sys.stderr)
        bridge.slots = fits
    # SIGTERM is the orchestrator's "done" when it cannot close this input first (it exits, and this
    # bridge dies with it, only once this has ended).
    signal.signal(signal.SIGTERM, lambda *_: threading.Thread(target=close, args=(ray, bridge), daemon=True).start())
    send({"op": "ready", "ray_version": ray.__version__, "cpus": cpus, "slots": bridge.slots, "nodes": nodes})
    try:
        while True:
            line = stdin.readline()
            if not line:
                break
            message = json.loads(line)
            op = message["op"]
            if op == "put":
                data = read_exact(stdin, message["bytes"])
                bridge.batches[message["batch"]] = ray.put(data)
            elif op == "run":
                bridge.submit(message["id"], message["batch"], message["job"])
            elif op == "point":
                bridge.submit_point(message["id"], message)
            elif op == "cancel":
                bridge.cancel(message["id"])
            elif op == "forget":
                bridge.batches.pop(message["batch"], None)
            else:
                raise ValueError(f"unknown op {op!r}")
    except EOFError:
        pass
    close(ray, bridge)


_closing = threading.Lock()


def close(ray, bridge):
    """The orchestrator is gone (or done): nothing of it may go on running on the cluster. Its actors
    are killed, its tasks cancelled, and the session is closed (a Ray Client's server then frees the
    session's actors at once instead of after its reconnect grace). All within CLOSE_TIMEOUT_S, on a
    thread of its own (a lock the caller holds cannot stall it), then the process exits."""
    if not _closing.acquire(blocking=False):
        return  # already closing
    done = threading.Event()

    def work():
        try:
            bridge.cancel_all()
            ray.shutdown()
        finally:
            done.set()

    threading.Thread(target=work, daemon=True).start()
    done.wait(CLOSE_TIMEOUT_S)
    os._exit(0)


if __name__ == "__main__":
    main()
