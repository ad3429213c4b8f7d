"""Counter-based random numbers for numba kernels.

A sample's random numbers are a hash of (seed, pixel, sample, dimension), so an image is the
same for a given ``--seed`` whatever the thread count or scheduling (``np.random`` inside a
``prange`` loop is not reproducible across threads).
"""

from __future__ import annotations

import numpy as np
from numba import njit

_GOLD = np.uint64(0x9E3779B97F4A7C15)
_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)
_S30 = np.uint64(30)
_S27 = np.uint64(27)
_S31 = np.uint64(31)
_S11 = np.uint64(11)
_INV53 = 1.0 / 9007199254740992.0


@njit(cache=True, inline="always")
def mix64(x):
    """splitmix64 finaliser of a uint64."""
    z = x + _GOLD
    z = (z ^ (z >> _S30)) * _M1
    z = (z ^ (z >> _S27)) * _M2
    return z ^ (z >> _S31)


@njit(cache=True, inline="always")
def key(seed, a, b):
    """A uint64 key for (seed, a, b); a and b are non-negative ints."""
    return mix64(mix64(mix64(np.uint64(seed)) ^ np.uint64(a)) ^ np.uint64(b))


@njit(cache=True, inline="always")
def key_prefix(seed, a):
    """The part of :func:`key` that depends on (seed, a) only: hoist it out of a loop over b;
    ``key_from(key_prefix(seed, a), b) == key(seed, a, b)``."""
    return mix64(mix64(np.uint64(seed)) ^ np.uint64(a))


@njit(cache=True, inline="always")
def key_from(prefix, b):
    """:func:`key` from its :func:`key_prefix`."""
    return mix64(prefix ^ np.uint64(b))


@njit(cache=True, inline="always")
def uniform(k, dim):
    """Uniform [0, 1) number number ``dim`` of the stream with key ``k``."""
    z = mix64(k ^ (np.uint64(dim) * _GOLD))
    return float(z >> _S11) * _INV53
