"""How long numba spends compiling and loading cached machine code in this process.

numba takes one global compiler lock for everything it does before a kernel can run:
typing and compiling a new signature, and loading a cached one from disk (unpickling and
linking its object code). The clock listens to numba's ``numba:compiler_lock`` event
(:mod:`numba.core.event`) and adds up the time the outermost acquisition is held: that is
``jit_seconds``. Real compilations (``numba:compile`` events, cache misses) are counted and
announced to :func:`on_compile` listeners, e.g. a progress bar that says the first run is
compiling.

The listeners are installed when numba is first imported (:mod:`vrr_clinic._jitcache`), so
a process that never imports numba reports 0 and pays nothing.

:class:`Stopwatch` splits a timed region into compute and JIT:
``seconds = wall − jit_seconds``.

:func:`compile_profile` gives, per compiled function, the thread CPU seconds its
compilation took, exclusive of the compilations nested in it (callees typed on the way);
with the environment variable ``VRR_COMPILE_PROFILE`` set to a file name the process writes
that profile there as JSON when it exits (``vrr bench startup`` reads it for its first runs).
"""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Callable

__all__ = ["install", "jit_seconds", "compilations", "on_compile", "mark", "since", "start_command",
           "command_jit_seconds", "compile_profile", "waiting", "Stopwatch", "PROFILE_ENV"]

#: environment variable: write :func:`compile_profile` to this file (JSON) at exit
PROFILE_ENV = "VRR_COMPILE_PROFILE"

_lock = threading.Lock()
_state = {"installed": False, "depth": 0, "t0": 0.0, "total": 0.0, "compiles": 0,
          "top_compiles": 0, "compile_depth": 0, "locked_calls": 0}
_callbacks: list[Callable[[str], None]] = []
_profile: dict[str, list[float]] = {}  # function -> [exclusive thread CPU s, compilations]
_tls = threading.local()  # per thread: stack of [thread CPU at start, nested CPU]


def jit_seconds() -> float:
    """Seconds this process has spent inside numba's compiler lock (compiling, loading
    cached kernels), including a region that is still open."""
    with _lock:
        t = _state["total"]
        if _state["depth"] > 0:
            t += time.perf_counter() - _state["t0"]
    return t


def mark() -> tuple[float, float]:
    """A point in time for :func:`since`: (wall clock, JIT clock)."""
    return time.perf_counter(), jit_seconds()


def since(m: tuple[float, float]) -> float:
    """Compute seconds since :func:`mark` ``m``: wall time minus the JIT time in between."""
    return max(0.0, (time.perf_counter() - m[0]) - (jit_seconds() - m[1]))


def start_command() -> None:
    """Mark the start of a CLI command: :func:`command_jit_seconds` counts from here."""
    _state["command_j0"] = jit_seconds()


def command_jit_seconds() -> float:
    """JIT seconds since :func:`start_command` (since the process started without one)."""
    return jit_seconds() - _state.get("command_j0", 0.0)


def compilations() -> int:
    """How many functions numba compiled in this process (cache misses; nested callees
    count once each)."""
    return _state["compiles"]


def on_compile(fn: Callable[[str], None]) -> Callable[[], None]:
    """Call ``fn(function_name)`` whenever numba starts compiling a function that is not
    nested in another compilation; returns a function that removes the listener."""
    _callbacks.append(fn)

    def remove() -> None:
        if fn in _callbacks:
            _callbacks.remove(fn)

    return remove


def _enter() -> None:
    with _lock:
        if _state["depth"] == 0:
            _state["t0"] = time.perf_counter()
            _state["locked_calls"] += 1
        _state["depth"] += 1


def _exit() -> None:
    with _lock:
        _state["depth"] -= 1
        if _state["depth"] == 0:
            _state["total"] += time.perf_counter() - _state["t0"]


class waiting:
    """Context manager: the wall time inside counts as JIT time, for a process that waits
    on another one compiling its kernels (:mod:`vrr_clinic.render.precompile`)."""

    def __enter__(self) -> waiting:
        _enter()
        return self

    def __exit__(self, *exc) -> None:
        _exit()


def _make_listeners():
    from numba.core import event

    class LockListener(event.Listener):
        def on_start(self, ev):
            _enter()

        def on_end(self, ev):
            _exit()

    class CompileListener(event.Listener):
        def on_start(self, ev):
            _state["compiles"] += 1
            _state["compile_depth"] += 1
            stack = getattr(_tls, "stack", None)
            if stack is None:
                stack = _tls.stack = []
            stack.append([time.thread_time(), 0.0])
            if _state["compile_depth"] == 1:
                _state["top_compiles"] += 1
                name = _dispatcher_name(ev.data)
                for fn in list(_callbacks):
                    try:
                        fn(name)
                    except Exception:  # noqa: BLE001 - a display callback must not break a job
                        pass

        def on_end(self, ev):
            _state["compile_depth"] -= 1
            stack = getattr(_tls, "stack", None)
            if not stack:
                return
            t0, nested = stack.pop()
            took = time.thread_time() - t0
            if stack:
                stack[-1][1] += took
            with _lock:
                rec = _profile.setdefault(_dispatcher_name(ev.data), [0.0, 0])
                rec[0] += max(0.0, took - nested)
                rec[1] += 1

    return event, LockListener(), CompileListener()


def _dispatcher_name(data) -> str:
    try:
        f = data["dispatcher"].py_func
        return f"{f.__module__}.{f.__qualname__}"
    except Exception:  # noqa: BLE001
        return "?"


def install() -> None:
    """Register the listeners with numba (idempotent; imports numba)."""
    with _lock:
        if _state["installed"]:
            return
        _state["installed"] = True
    event, lock_l, comp_l = _make_listeners()
    event.register("numba:compiler_lock", lock_l)
    event.register("numba:compile", comp_l)
    path = os.environ.get(PROFILE_ENV)
    if path:
        import atexit

        atexit.register(_write_profile, path)


def compile_profile() -> dict[str, dict]:
    """Per compiled function (``module.qualname``): ``cpu_s``, the thread CPU seconds of its
    compilations exclusive of the nested ones, and ``compilations`` (signatures); most
    expensive first. Empty until :func:`install` and a compilation."""
    with _lock:
        items = sorted(_profile.items(), key=lambda kv: -kv[1][0])
    return {k: {"cpu_s": v[0], "compilations": v[1]} for k, v in items}


def _write_profile(path: str) -> None:
    import json

    try:
        with open(path, "w", encoding="utf-8") as fh:
            json.dump(compile_profile(), fh)
    except OSError:  # a profile that cannot be written must not fail the command
        pass


class Stopwatch:
    """Wall time of a region split into compute and numba JIT time.

    ``seconds``: wall time minus the time numba spent compiling or loading cached kernels
    in the region (the compute alone); ``jit_seconds``: that JIT time; ``wall_seconds``:
    both. Read them at the end of the region (or :meth:`stop` to freeze them)."""

    def __init__(self) -> None:
        self._t0 = time.perf_counter()
        self._j0 = jit_seconds()
        self._end: tuple[float, float] | None = None

    def stop(self) -> Stopwatch:
        """Freeze the region's times at now; returns the stopwatch."""
        self._end = (time.perf_counter(), jit_seconds())
        return self

    def _now(self) -> tuple[float, float]:
        return self._end if self._end is not None else (time.perf_counter(), jit_seconds())

    @property
    def wall_seconds(self) -> float:
        """Wall time of the region (s), compilation included."""
        return self._now()[0] - self._t0

    @property
    def jit_seconds(self) -> float:
        """Time numba spent compiling or loading cached kernels in the region (s)."""
        return self._now()[1] - self._j0

    @property
    def seconds(self) -> float:
        """The compute alone (s): wall time minus the JIT time, never negative."""
        t, j = self._now()
        return max(0.0, (t - self._t0) - (j - self._j0))
