"""Render stage: the retina / film ray tracer of the founding paper's second approach.

Modules: ``scene`` (TOML scenes, numba intersection, BVH for big scenes), ``textures``,
``lightfield`` (two-plane light fields as EXR slices), ``mosaic`` (Curcio cone mosaic),
``optics_path`` (a core system packed forward and reversed for the kernels), ``camera``
(exit-pupil bounds, sampling, radiometry, focusing, light tracing of point sources),
``imageio`` (EXR / PNG), ``bench`` and ``commands`` (``vrr trace``, ``vrr lightfield``,
``vrr mosaic``, ``vrr bench render``). See ``docs/render.md``.
"""
