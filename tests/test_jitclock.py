"""jit_seconds counts numba's compilation and cache loading, not the compute."""

import time

import numba
import numpy as np

from vrr_clinic import jitclock


def test_compile_is_counted_and_compute_is_not():
    jitclock.install()

    @numba.njit(cache=False)
    def spin(n):
        s = 0.0
        for i in range(n):
            s += np.sqrt(i)
        return s

    seen = []
    remove = jitclock.on_compile(seen.append)
    try:
        sw = jitclock.Stopwatch()
        spin(10)  # compiles
        first = sw.stop()
    finally:
        remove()
    assert first.jit_seconds > 0.01 and seen and seen[0].endswith("spin")
    assert jitclock.compilations() >= 1
    sw = jitclock.Stopwatch()
    spin(10)
    time.sleep(0.05)  # compute-like wall time, no compiler lock
    second = sw.stop()
    assert second.jit_seconds < 0.005
    assert abs(second.seconds + second.jit_seconds - second.wall_seconds) < 1e-9
    assert second.seconds >= 0.05


def test_compile_profile_is_exclusive_of_nested_compilations(tmp_path):
    """Per function, the compile CPU excludes the callees compiled while typing it; with
    VRR_COMPILE_PROFILE set the process writes the profile at exit."""
    import json
    import os
    import subprocess
    import sys

    code = """
import numba, numpy as np
from vrr_clinic import jitclock
jitclock.install()

@numba.njit(cache=False)
def callee(x):
    s = 0.0
    for i in range(x.shape[0]):
        s += np.sin(x[i]) * np.cos(x[i])
    return s

@numba.njit(cache=False)
def caller(x):
    return callee(x) + 1.0

caller(np.ones(3))
p = jitclock.compile_profile()
me = [k for k in p if k.endswith('.caller')][0]
inner = [k for k in p if k.endswith('.callee')][0]
print(p[me]['compilations'], p[inner]['compilations'])
"""
    path = tmp_path / "profile.json"
    env = dict(os.environ, VRR_COMPILE_PROFILE=str(path))
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                         check=True)
    assert out.stdout.split() == ["1", "1"]
    prof = json.loads(path.read_text())
    caller = next(v for k, v in prof.items() if k.endswith(".caller"))
    callee = next(v for k, v in prof.items() if k.endswith(".callee"))
    total = sum(v["cpu_s"] for v in prof.values())
    # the callee's own compilation is not counted again in its caller's
    assert caller["cpu_s"] > 0 and callee["cpu_s"] > 0
    assert caller["cpu_s"] + callee["cpu_s"] <= total + 1e-9
    assert list(prof) == sorted(prof, key=lambda k: -prof[k]["cpu_s"])
