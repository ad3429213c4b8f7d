"""Optics core: rays, surfaces, media, the sequential trace kernel, eyes, lenses, PSF and refraction.

Modules: ``rays`` (``RayBundle``, status codes), ``surfaces``, ``media``, ``kernel`` (the one
numba trace kernel), ``system`` (``SequentialSystem``, paraxial analysis, reversed systems),
``eyes`` (schematic eyes, eye files), ``lenses`` (pbrt lens tables), ``correction``
(sphero-cylinders, power vectors), ``sampling``, ``photometry``, ``psf`` / ``psf_kernels``
(geometric PSF and Strehl ratio), ``refract`` (objective refraction). See ``docs/optics.md``
and ``docs/psf-refraction.md``.
"""
