"""Corneal topography: Placido devices, ring images, ring detection, reconstruction, uncertainty.

Modules: ``device`` (camera + Placido target), ``synth`` (forward renderer), ``rings`` (ring
detector), ``reconstruct`` (spline fitting of normals, Halstead et al. 1996), ``arcstep``
(baseline), ``maps`` / ``indices`` (maps, Sim-K, keratoconus indices), ``cso`` (CSO exports),
``uncertainty`` (emcee credible intervals). See ``docs/topography-rings.md``,
``docs/topography-analysis.md`` and ``docs/topography-uncertainty.md``.
"""
