"""The render kernel compiled in a second process while the first one focuses the camera.

A first ``vrr trace`` after an install compiles, one after the other under numba's global
compiler lock, the forward light tracer (the focusing), the exit-pupil bounds and the render
kernel (:func:`vrr_clinic.render.integrator._render_chunks`, the largest: about 60 % of the
compilation). The render kernel's argument types do not depend on the focus, so
:func:`start` hands its compilation to a child process (the same camera built without
focusing, the same scene) that writes it into the shared numba cache, while this process
compiles the other two; :func:`wait` (run just before the render kernel, from
:data:`vrr_clinic.render.integrator.BEFORE_KERNEL`) waits for the child, and the kernel
then loads from the cache. With a core to spare that takes the focusing's and the bounds'
compilation off the critical path; when the kernel is cached
already (every run but the first) or the machine is busy, no child is started and the
kernels compile in this process as before. Results do not depend on which process compiled
the kernel (the same code, the same machine code in the cache).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np

__all__ = ["render_signature", "start", "wait", "needed", "worth_starting"]

_pending: list[subprocess.Popen] = []
_pending_cleanup: list[bool] = []


def render_signature(cam, scene, spp: int = 16) -> tuple:
    """The numba argument types of the render kernel for ``cam`` and ``scene`` (what
    :func:`~vrr_clinic.render.integrator._render_kernel` passes to ``_render_chunks``):
    types only, so a film position or a focus does not change them."""
    from numba import typeof

    p = cam.path
    pixels = (np.zeros((1, 2)), np.zeros((1, 2)), np.zeros(1, np.int64))
    sampling = (int(spp), 0, 0, True, 1.0)
    pupil = (np.zeros(1, np.int64), np.zeros(2, np.int64), 1.0, 1.0, 1, 1.0)
    acc = (np.zeros(1), np.zeros(1), np.zeros(1, np.int64), np.zeros(1, np.int64),
           np.zeros(1, np.int64))
    first = typeof(0)
    return (first, first, first, typeof(pixels), typeof(sampling), typeof(p.back_optics),
            typeof(p.film), typeof(pupil), typeof(scene.packed()), typeof(acc))


def needed() -> bool:
    """True when the render kernel has no cached machine code at all (a first run). A
    scene of another kind (its own build, :func:`vrr_clinic.render.scene.scene_features`)
    on a machine that has cached some build compiles in this process."""
    from .integrator import _render_chunks

    try:
        return not os.path.exists(_render_chunks._cache._cache_file._index_path)
    except AttributeError:  # another numba's cache layout: do not guess
        return False


def worth_starting(n_threads: int, load_1min: float, cores: int) -> bool:
    """A second compiling process pays only with a core to spare: numba may use two threads
    or more and the load average leaves at least half a core free (on a busy machine the
    child only adds its start-up and the kernels both processes compile, about 1.5 s CPU)."""
    return n_threads >= 2 and cores - load_1min >= 0.5


def start(camera_args: dict, scene_path: str) -> bool:
    """Start the child that compiles the render kernel for the camera ``make_camera`` builds
    from ``camera_args`` (without ``focus_m``) and the scene at ``scene_path``, if the
    kernel is not cached and :func:`worth_starting`; True if started."""
    from ..threads import threads

    try:
        load = os.getloadavg()[0]
    except OSError:
        return False
    if not worth_starting(threads(), load, os.cpu_count() or 1) or not needed():
        return False
    from ..jitclock import PROFILE_ENV

    args = {k: v for k, v in camera_args.items() if k != "focus_m"}
    env = dict(os.environ)
    if env.get(PROFILE_ENV):  # the child's compile profile beside this process's
        env[PROFILE_ENV] += ".child"
    try:
        proc = subprocess.Popen(
            [sys.executable, "-c", "from vrr_clinic.render.precompile import _child; _child()",
             json.dumps({"camera": args, "scene": str(scene_path)})], env=env,
            stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    except (OSError, TypeError, ValueError):  # TypeError: arguments JSON cannot carry
        return False
    if not _pending_cleanup:
        import atexit

        atexit.register(_stop_pending)
        _pending_cleanup.append(True)
    _pending.append(proc)
    from .integrator import BEFORE_KERNEL

    BEFORE_KERNEL.append(wait)
    return True


def _stop_pending() -> None:
    """At exit: a child still compiling (the command failed before its render) is stopped."""
    while _pending:
        proc = _pending.pop()
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def wait(timeout_s: float = 600.0) -> None:
    """Wait for a child started by :func:`start` (its compiled kernel is then in the cache;
    a child that failed only means this process compiles the kernel itself)."""
    if not _pending:
        return
    from ..jitclock import waiting

    with waiting():  # compilation, seen from here: jit_seconds, not compute
        while _pending:
            proc = _pending.pop()
            try:
                proc.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()


def _child() -> None:
    """The child's work: build the camera (no focusing) and the scene, compile the kernel."""
    from .camera_setup import make_camera
    from .integrator import _render_chunks
    from .scene import load_scene

    spec = json.loads(sys.argv[1])
    cam_args = dict(spec["camera"])
    cam = make_camera(cam_args.pop("spec"), **cam_args)
    _render_chunks.compile(render_signature(cam, load_scene(spec["scene"])))
