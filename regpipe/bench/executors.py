"""Where tasks run: a local pool of worker processes, or a Dask cluster.

Both take task payloads (plain JSON data) and call ``on_result`` with one JSON
record per task, in completion order.  Payloads and records cross process
boundaries as JSON text, never as pickles.
"""

from __future__ import annotations

import itertools
import json
import multiprocessing
import os
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable
from multiprocessing.connection import wait

from regpipe import runtime
from regpipe.bench.task import failed_record, run_task, warm_up
from regpipe.errors import SpecError, one_line
from regpipe.kit import warmup

OnResult = Callable[[dict], None]
#: ``on_note(line, warming)``: a line to show the user (the runner prints it, above its progress bar if any);
#: ``warming``: the workers are still warming up (compiling) after it.
OnNote = Callable[[str, bool], None]


#: Dask tasks submitted ahead per worker: enough to keep each busy, few enough that memory stays bounded.
IN_FLIGHT_PER_WORKER = 4

#: How long a worker may take to start: imports, then compiling every pipeline of the sweep on a cold cache.
START_TIMEOUT_S = 1800.0


def pipelines_of(payloads: Iterable[dict]) -> list[dict]:
    """The distinct pipelines of these tasks, as payloads that :func:`warm_up` takes."""
    seen: dict[str, dict] = {}
    for data in payloads:
        seen.setdefault(json.dumps(data["pipeline"], sort_keys=True), {"pipeline": data["pipeline"]})
    return list(seen.values())


def _worker(conn, warm: str, threads: int) -> None:
    # Start-up first: a share of the cores, imports, then every pipeline of the sweep warmed up (compiled), so
    # none of it counts against a task's limit and a task killed for its limit leaves the compiled cache for
    # the next. Then say how long that took, and: each task's JSON in, its record's JSON out, until the pipe closes.
    runtime.configure()  # before numba's pool and any plugin's OpenMP start (inherited from the parent, else set)
    import signal
    import warnings

    warnings.simplefilter("ignore")  # other libraries' warnings, as in the command (regpipe.cli.guards)

    import numba

    # Ctrl-C reaches the whole process group: the parent stops the workers and says so, once; a worker
    # whose parent is gone (SIGTERM, a kill) finds its pipe closed and leaves without a traceback.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    os.environ["OMP_NUM_THREADS"] = str(threads)  # OpenMP libraries (Open3D) read it when they start
    numba.set_num_threads(min(threads, numba.config.NUMBA_NUM_THREADS))
    from regpipe.registry import default_registry

    default_registry()

    def compiling(estimate_s: float, measured: bool) -> None:  # numba has started compiling: the parent says so
        try:
            conn.send_bytes(json.dumps({"compiling": [estimate_s, measured]}).encode("utf-8"))
        except OSError:  # the parent is gone: found below
            pass

    # watched: whether numba compiled anything, or loaded every kernel from its cache (regpipe.kit.warmup.watch)
    with warmup.watch(compiling, label=f"bench worker: {warm}") as watched:
        seconds = sum(warm_up(data) for data in json.loads(warm))
    try:
        conn.send_bytes(json.dumps({"warmup_s": seconds, "compiled": watched.compiled}).encode("utf-8"))
        while True:
            message = conn.recv_bytes()
            record = run_task(json.loads(message))
            conn.send_bytes(json.dumps(record).encode("utf-8"))
    except (EOFError, OSError):  # the parent closed the pipe, or is gone
        return


class _Slot:
    """One worker process and the task it is running."""

    def __init__(self, context, warm: str, threads: int, notes: _WarmupNotes | None = None):
        parent, child = context.Pipe()
        self.process = context.Process(target=_worker, args=(child, warm, threads), daemon=True)
        self.process.start()
        child.close()
        self.conn = parent
        self.payload: dict | None = None
        self.started = 0.0
        self.ready = False
        self.warmup_s = 0.0
        self.notes = notes

    def wait_ready(self, timeout: float = START_TIMEOUT_S) -> None:
        deadline = time.perf_counter() + timeout
        while not self.ready:
            try:
                if not self.conn.poll(max(0.0, deadline - time.perf_counter())):
                    raise RuntimeError(f"a bench worker did not start within {timeout:g} s")
                message = json.loads(self.conn.recv_bytes())
            except (EOFError, OSError):
                raise RuntimeError(f"a bench worker died while starting (exit code {self.process.exitcode})") from None
            if "compiling" in message:  # before its warm-up's end: numba has started compiling
                if self.notes is not None:
                    self.notes.compiling(*message["compiling"])
                continue
            self.warmup_s = message["warmup_s"]
            self.ready = True
            if self.notes is not None:
                self.notes.ready(self.warmup_s, message.get("compiled", 0))

    def give(self, payload: dict) -> None:
        self.wait_ready()
        self.payload, self.started = payload, time.perf_counter()
        self.conn.send_bytes(json.dumps(payload).encode("utf-8"))

    def stop(self) -> None:
        self.conn.close()
        self.process.join(timeout=1.0)
        if self.process.is_alive():
            self.process.kill()
            self.process.join()


class _WarmupNotes:
    """The lines that say what the workers' warm-up does, each once per sweep: that kernels are compiling (when a
    worker's numba starts compiling, with about how long that takes), then how long the first worker to be ready
    took and whether it compiled or loaded every kernel from the cache. Workers started later (after a timeout)
    warm up quietly."""

    def __init__(self, on_note: OnNote | None):
        self.on_note, self.said_compiling, self.said_ready = on_note, False, False

    def compiling(self, estimate_s: float, measured: bool) -> None:
        if not self.said_compiling and not self.said_ready and self.on_note is not None:
            self.said_compiling = True
            self.on_note(warmup.compiling_line(estimate_s, measured), True)

    def ready(self, seconds: float, compiled: int) -> None:
        if not self.said_ready and self.on_note is not None:
            self.said_ready = True
            self.on_note(warmup.warmed_line(seconds, compiled), False)


class LocalExecutor:
    """``workers`` processes; a task past ``time_limit_s`` is killed with its worker and recorded as a timeout.

    Each worker warms every pipeline of the sweep up before its first task;
    ``warmup_s`` adds up the seconds that took, over all workers started.
    Each worker gets ``threads`` = cores // workers threads for numba and
    OpenMP, so parallel kernels of tasks running side by side do not fight over
    the cores (``--workers 1`` gives a task every core).
    """

    name = "local"

    def __init__(self, workers: int | None = None, time_limit_s: float = 300.0):
        if workers is not None and workers < 1:
            raise SpecError(f"--workers must be >= 1, got {workers}")
        self.workers = workers or max(1, (os.cpu_count() or 1))
        self.time_limit_s = time_limit_s
        self.threads = max(1, (os.cpu_count() or 1) // self.workers)
        self.warmup_s = 0.0
        self.on_note: OnNote | None = None  # set by the runner: where the lines about the warm-up go

    def map(self, payloads: Iterable[dict], on_result: OnResult, pipelines: list[dict] | None = None) -> None:
        """Run every payload; ``pipelines`` (what :func:`pipelines_of` gives) lets the payloads be a stream, taken
        a few at a time: memory stays bounded whatever the task count.  Without it they are listed first."""
        if pipelines is None:
            payloads = list(payloads)
            pipelines = pipelines_of(payloads)
        source = iter(payloads)
        pending = deque(itertools.islice(source, self.workers))  # a worker a task, and the rest as slots free up
        if not pending:
            return
        context = multiprocessing.get_context("spawn")  # no fork: worker threads of numpy/numba stay sane
        warm = json.dumps(pipelines)
        self._notes = _WarmupNotes(self.on_note)
        slots = [_Slot(context, warm, self.threads, self._notes) for _ in range(len(pending))]
        try:
            while True:
                for slot in slots:
                    if not pending:
                        pending.extend(itertools.islice(source, 1))
                    if slot.payload is None and pending:
                        slot.give(pending.popleft())
                busy = [s for s in slots if s.payload is not None]
                if not busy:
                    return
                now = time.perf_counter()
                timeout = max(0.0, min(s.started + self.time_limit_s - now for s in busy))
                ready = wait([s.conn for s in busy], timeout=timeout)
                for i, slot in enumerate(slots):
                    if slot.payload is None:
                        continue
                    if slot.conn in ready:
                        try:
                            record = json.loads(slot.conn.recv_bytes())
                        except (EOFError, OSError):
                            code = slot.process.exitcode
                            record = failed_record(slot.payload, "error", f"worker process died (exit code {code})",
                                                   time.perf_counter() - slot.started)
                            slot.stop()
                            pending.extend(itertools.islice(source, 1) if not pending else ())
                            slots[i] = slot = self._replace(context, slot, record, on_result, warm, bool(pending))
                            continue
                        slot.payload = None
                        on_result(record)
                    elif time.perf_counter() - slot.started >= self.time_limit_s:
                        record = failed_record(slot.payload, "timeout", f"over the time limit of {self.time_limit_s:g} s",
                                               time.perf_counter() - slot.started)
                        slot.process.kill()
                        slot.stop()
                        pending.extend(itertools.islice(source, 1) if not pending else ())
                        slots[i] = self._replace(context, slot, record, on_result, warm, bool(pending))
        finally:
            for slot in slots:
                self.warmup_s += slot.warmup_s
                slot.stop()

    def _replace(self, context, slot: _Slot, record: dict, on_result: OnResult, warm: str, more: bool) -> _Slot:
        """Record the lost task; a new worker only while tasks wait (else an idle slot, already stopped)."""
        self.warmup_s += slot.warmup_s
        slot.warmup_s, slot.payload = 0.0, None
        on_result(record)
        return _Slot(context, warm, self.threads, self._notes) if more else slot


def _run_json(message: str, time_limit_s: float) -> str:
    """Dask task body: warm up, then run in a thread so the limit holds; a late task is abandoned, not awaited.

    The warm-up (compiling on a fresh worker) is outside the limit and goes into the record's timings.
    """
    runtime.configure()  # a worker of a remote cluster started without it: effective before its first parallel run
    data = json.loads(message)
    warmup_s = warm_up(data)
    box: list[dict] = []
    thread = threading.Thread(target=lambda: box.append(run_task(data)), daemon=True)
    start = time.perf_counter()
    thread.start()
    thread.join(time_limit_s)
    record = box[0] if box else failed_record(data, "timeout", f"over the time limit of {time_limit_s:g} s",
                                              time.perf_counter() - start)
    record["timings"]["warmup_s"] = warmup_s + (record["timings"].get("warmup_s") or 0.0)
    return json.dumps(record)


def _check_address(address: str) -> None:
    """Refuse a malformed or unusable scheduler address now: Client would fail only when the sweep starts.

    Well-formed addresses can still be unusable from here, and Client says so
    with a bare TypeError or FutureWarning: tls:// without certificates (regpipe
    has no options for them: they come from the Dask configuration alone), an
    inproc:// scheduler outside this process, a protocol Dask has removed (ucx).
    """
    import warnings

    from distributed.comm import get_address_host_port, parse_address
    from distributed.comm.inproc import global_manager
    from distributed.comm.registry import get_backend
    from distributed.security import Security

    unusable = None
    try:
        if not address.strip():
            raise ValueError("empty address")
        scheme, location = parse_address(address)
        backend = get_backend(scheme)
        if scheme in ("tcp", "tls", "ws", "wss"):  # host:port schemes; the port must be a real one
            _, port = get_address_host_port(address if "://" in address else f"tcp://{address}")
            if not 0 < port < 65536:
                raise ValueError(f"port {port} is not in 1..65535")
        if scheme == "tls" and Security().get_connection_args("client")["ssl_context"] is None:
            unusable = ("tls:// needs TLS certificates and the Dask configuration names none "
                        "(distributed.comm.tls.ca-file, .client.cert, .client.key)")
        elif scheme == "inproc":
            try:
                listening = global_manager.get_listener_for(location) is not None
            except ValueError:  # the address of another process (or malformed): not reachable from here
                listening = False
            if not listening:
                unusable = "inproc:// reaches only a scheduler inside this same process, and none listens there"
        elif scheme not in ("tcp", "tls", "ws", "wss", "inproc"):
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # the removed ucx backend warns, then raises the same text
                backend.get_address_host(location)
    except ValueError as exc:
        raise SpecError(f"--scheduler {address!r}: not a Dask scheduler address ({one_line(exc)}); "
                        f"expected e.g. tcp://HOST:8786") from None
    except (OSError, TypeError, Warning, ImportError, RuntimeError) as exc:  # OSError: unreadable TLS files
        unusable = f"this address cannot be used ({one_line(exc)})"
    if unusable is not None:
        raise SpecError(f"--scheduler {address!r}: {unusable}; use e.g. tcp://HOST:8786")


class DaskExecutor:
    """Tasks on a Dask cluster: ``scheduler`` address, or a LocalCluster on 127.0.0.1 when None."""

    name = "dask"

    def __init__(self, scheduler: str | None = None, workers: int | None = None, time_limit_s: float = 300.0):
        try:
            import distributed  # noqa: F401
        except ImportError:
            raise SpecError("--executor dask needs dask.distributed: pip install 'regpipe[dask]'") from None
        if scheduler is not None:
            _check_address(scheduler)
        self.scheduler, self.workers, self.time_limit_s = scheduler, workers, time_limit_s
        self.on_note: OnNote | None = None  # set by the runner: where the line about the warm-up goes

    def map(self, payloads: Iterable[dict], on_result: OnResult, pipelines: list[dict] | None = None) -> None:
        """Run every payload on the cluster, at most IN_FLIGHT_PER_WORKER per worker submitted at a time (a
        stream of a million tasks is never listed); ``pipelines`` is unused: workers warm up in their first task."""
        from distributed import Client, LocalCluster, as_completed

        source = iter(payloads)
        first = list(itertools.islice(source, 1))
        if not first:
            return
        if self.on_note is not None:  # the warm-up runs inside each worker's first task: nothing to tell it by here
            self.on_note("the Dask workers warm up before their first task: compiling regpipe's kernels where their "
                         f"cache lacks them takes about {warmup.TYPICAL_COMPILE_S:.0f} s on two cores for the default "
                         "pipeline (outside the time limit; warmup_s in each record)", False)
        cluster = None
        if self.scheduler is None:
            # the workers' parallel runtimes wait passively (regpipe.runtime), set before each worker process starts
            runtime.configure()
            cluster = LocalCluster(n_workers=self.workers or max(1, os.cpu_count() or 1), threads_per_worker=1,
                                   host="127.0.0.1", dashboard_address=None, processes=True,
                                   env=runtime.wait_variables())
        try:
            with Client(self.scheduler or cluster, timeout="30s") as client:
                def submit(data: dict):
                    return client.submit(_run_json, json.dumps(data), self.time_limit_s, pure=False)

                workers = max(1, len(client.scheduler_info().get("workers", {})) or (self.workers or 1))
                window = itertools.chain(first, source)
                running = as_completed([submit(p) for p in itertools.islice(window, IN_FLIGHT_PER_WORKER * workers)])
                for future in running:
                    on_result(json.loads(future.result()))
                    for data in itertools.islice(window, 1):  # one in for each one out
                        running.add(submit(data))
        except OSError as exc:
            raise SpecError(f"cannot reach the Dask scheduler {self.scheduler!r} ({exc})") from None
        finally:
            if cluster is not None:
                cluster.close()
