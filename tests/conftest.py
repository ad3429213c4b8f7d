"""Session-wide settings of the test suite."""

import os

# The suite renders many kinds of scenes from an empty numba cache (CI): give them all the
# render kernel's full build, one compilation instead of one per kind of scene. The builds
# of each kind are compared with the full build bit for bit in
# tests/render/test_render_builds.py, which runs without this setting; subprocesses of the
# tests inherit it.
os.environ.setdefault("VRR_RENDER_BUILD", "full")
