"""Vision simulation: HDR charts and scenes, PSF convolution with glare, tone mapping, acuity.

Modules: ``image`` (``HDRImage``, EXR), ``charts`` / ``sloan`` (acuity charts), ``scene`` (night
road), ``psfs`` (eye PSFs), ``convolve`` (HDR FFT convolution), ``glare`` (CIE 146, Spencer
1995), ``simulate``, ``tonemap``, ``acuity`` (ideal observer). See ``docs/vision.md``.
"""
