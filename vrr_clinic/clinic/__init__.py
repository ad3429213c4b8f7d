"""The clinic: patient records, the cached per-patient pipeline, PDF reports and cohorts.

Modules: ``record`` (``patient.toml``), ``stages`` (adapters over the other stages, quality
presets), ``cache`` (content-hash stage cache), ``pipeline`` (``run_patient``), ``report`` /
``figures`` / ``layout`` (the PDF), ``cohort`` (SQLite, process pool or Dask, de-identified
export). See ``docs/clinic.md``.
"""
