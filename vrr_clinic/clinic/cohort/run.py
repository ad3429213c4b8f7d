"""``run_cohort``: claim records, hand them to an engine, commit what finishes."""

from __future__ import annotations

import collections
import logging
import os
import sqlite3
import time
from pathlib import Path
from typing import Any

from ...errors import UserError
from .claims import _Claims
from .db import _HOST, WORKER_TIMEOUT_S, _all_rows, _commit, _now, _transaction, open_db
from .engines import _Dask, _Inline, _LocalPool, check_scheduler_address
from .records import _discover, _done_row, _Entry, _is_done
from .rows import _entry_failure

log = logging.getLogger("vrr_clinic.clinic")


def run_cohort(source: str | Path, db: str | Path, *, workers: int = 1,
               scheduler=None, quality: str = "draft", cache_dir: str | Path | None = "default",
               report_dir: str | Path | None = None, summary_pdf: str | Path | None = None,
               progress: bool = True, log_file: str | Path | None = None,
               log_level: str = "info", worker_timeout: float = WORKER_TIMEOUT_S
               ) -> dict[str, Any]:
    """Run every record of ``source`` (a folder of patient folders or a CSV list) into the
    database ``db``; see the module docstring. Returns the JSON summary."""
    from ..cache import StageCache, default_cache_dir
    from ..pipeline import setup_logging
    from ..stages import quality_knobs

    t0 = time.perf_counter()
    started = _now()
    quality_knobs(quality)  # validate early
    if workers < 1:
        raise UserError(f"--workers must be >= 1, got {workers}")
    if not (worker_timeout > 0):
        raise UserError(f"--worker-timeout must be a positive number of seconds, got "
                        f"{worker_timeout}")
    if isinstance(scheduler, str):
        scheduler = check_scheduler_address(scheduler)
    cdir = None if cache_dir is None else str(
        default_cache_dir() if cache_dir == "default" else Path(cache_dir))
    if cdir is not None:
        StageCache(cdir)  # a --cache-dir that is a file: one line, before any work
    logp = str(setup_logging(log_file, cache_dir, log_level))
    rdir = None if report_dir is None else str(_report_dir(report_dir))
    entries = _discover(source, rdir)
    con = open_db(db)
    claims = _Claims(con)
    counts = {"succeeded": 0, "unreliable": 0, "failed": 0, "skipped": 0, "by_other": 0}
    todo = collections.deque()
    for e in entries:
        if _is_done(_done_row(con, e.key), e, quality):
            counts["skipped"] += 1
        else:
            todo.append(e)
    log.info("cohort: %d records, %d to run, %d already done", len(entries), len(todo),
             counts["skipped"])
    outcome = "aborted"
    engine = None
    try:
        engine = (_Dask(scheduler, worker_timeout) if scheduler is not None else
                  _LocalPool(workers, quality) if workers > 1 and len(todo) > 1 else _Inline())
        with _bar(progress, len(todo)) as b:
            task = b.add_task("cohort", total=len(todo)) if b else None

            def finished(e: _Entry, row: dict) -> None:
                _commit(con, row, claims)
                st = row["status"]
                counts[{"ok": "succeeded"}.get(st, st)] += 1
                if st == "failed":
                    log.warning("record %s failed: %s %s", row["log_tag"],
                                row.get("error_code"), row.get("error_field") or "")
                if b:
                    b.update(task, advance=1, description=f"cohort: {e.patient_id or '?'} "
                             f"{e.eye or ''} {st}")

            _drive(engine, todo, claims, quality, cdir, logp, log_level, counts, finished)
        outcome = "completed"
        secs = time.perf_counter() - t0
        out = {"patients": len(entries), **counts, "seconds": round(secs, 3), "db": str(db),
               "workers": workers, "log": logp,
               "scheduler": None if scheduler is None else str(
                   getattr(scheduler, "scheduler_address", scheduler))}
        if summary_pdf is not None:
            from ..report import write_cohort_report

            out["summary_pdf"] = str(write_cohort_report(summary_pdf, _all_rows(con)))
        return out
    except KeyboardInterrupt:
        outcome = "interrupted"
        raise
    except UserError as exc:
        outcome = f"aborted: {' '.join(str(exc).split())[:200]}"
        raise
    finally:
        if engine is not None:
            engine.close()
        claims.release_all()
        try:
            with _transaction(con):
                con.execute("INSERT INTO runs VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                            (started, _now(), outcome, len(entries), counts["succeeded"],
                             counts["unreliable"], counts["failed"], counts["skipped"],
                             counts["by_other"], time.perf_counter() - t0, quality,
                             None if scheduler is None else str(
                                 getattr(scheduler, "scheduler_address", scheduler)),
                             _HOST, os.getpid()))
        except sqlite3.Error:
            log.warning("cohort: could not record the run")
        con.close()


def _report_dir(report_dir) -> Path:
    from ...atomic_write import sweep_stale
    from ...errors import require_folder

    p = require_folder(report_dir, "--reports")

    sweep_stale(p)
    return p.resolve()


def _drive(engine, todo, claims: _Claims, quality, cdir, logp, log_level, counts,
           finished) -> None:
    """Claim records while the engine has room, hand them to it, commit what finishes.
    Records another live process holds are looked at once more at the end (run if their
    claim went stale, else counted as ``by_other``)."""
    deferred: list[_Entry] = []
    second_pass = False
    n_flight = 0
    while True:
        while todo and engine.free() > 0:
            e = todo.popleft()
            state = claims.take(e, quality)
            if state == "done":
                counts["by_other"] += 1
                continue
            if state == "busy":  # another live process runs it
                if second_pass:
                    counts["by_other"] += 1
                else:
                    deferred.append(e)
                continue
            if e.error is not None:  # did not load: its failure needs no worker
                finished(e, _entry_failure(e, quality, e.error))
                continue
            engine.submit(e, (e.folder, quality, cdir, e.report, logp, log_level))
            n_flight += 1
        if n_flight == 0:
            if deferred and not second_pass:
                second_pass = True
                todo.extend(deferred)
                deferred = []
                continue
            return
        for e, row in engine.wait(2.0, on_start=claims.worker):
            n_flight -= 1
            finished(e, row)
        claims.beat()


def _bar(enabled: bool, n: int):
    from ..pipeline import _NullProgress, _progress

    return _progress(True, n) if enabled and n else _NullProgress()


