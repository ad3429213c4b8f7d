"""The render kernel compiled in a second process: the child must compile exactly the
signature the render then calls, or the first run compiles twice."""

from __future__ import annotations

import pytest

from vrr_clinic.render import precompile
from vrr_clinic.render.camera_setup import make_camera
from vrr_clinic.render.integrator import _render_chunks, render
from vrr_clinic.render.scene import load_scene
from vrr_clinic.resources import charts_dir


@pytest.mark.parametrize("spec, focus_m", [("dgauss.50mm", 1.0), ("navarro", 0.5)])
def test_signature_from_the_unfocused_camera_is_the_one_the_render_compiles(spec, focus_m):
    scene = load_scene(charts_dir() / "scenes" / "checker_1m.toml")
    focused = make_camera(spec, focus_m=focus_m)
    render(focused, scene, width=8, height=8, spp=2, adaptive=0.0)
    compiled = [tuple(sig) for sig in _render_chunks.signatures]
    # the child builds the camera without focusing: the types are the same
    predicted = precompile.render_signature(make_camera(spec), scene, spp=2)
    assert predicted in compiled
    # types only: the sample count does not make another kernel
    assert precompile.render_signature(make_camera(spec), scene, spp=64) == predicted


def test_a_child_only_with_a_core_to_spare():
    assert precompile.worth_starting(2, 0.9, 2)
    assert not precompile.worth_starting(2, 1.7, 2)  # the other core busy
    assert not precompile.worth_starting(1, 0.0, 8)  # numba on one thread
    assert precompile.worth_starting(8, 5.0, 8)


def test_wait_without_a_child_returns_at_once():
    precompile.wait()
    precompile.wait(timeout_s=0.0)
