"""The generated benchmark report: ``vrr bench all [--quick]``.

One command runs, for every stage, a sweep of that stage's quality knob (median wall time of
several runs, error against a named independent reference), the stage's peer side by side in
the same run (optiland for the trace kernel, ``scipy.signal.fftconvolve`` for the
convolution, arc-step for the corneal reconstruction) and the "skip what a scene does not
need" rules with and without the skip; then it writes ``docs/benchmarks.md`` and one PNG per
stage in ``docs/img/bench/`` from exactly those measurements.

Modules: :mod:`.budget` (the tiny / quick / full sizes), :mod:`.sweeps` (one runner per
stage), :mod:`.skips` (the skip rules), :mod:`.peers` (locating and running optiland), this
module (orchestration, machine facts, markdown and plots). Every heavy import sits inside a
function. :func:`run_report` is what ``vrr bench all`` calls. The markdown and the PNGs are rendered
from the returned dict only (:func:`markdown`, :func:`plot_section`), so every figure on the
page is one measured in that run; :func:`fmt` is the one number format used.
"""

from __future__ import annotations

import datetime as _dt
import math
import os
import platform
import time
import traceback
from pathlib import Path

__all__ = ["Context", "fmt", "machine_facts", "run_report", "markdown", "plot_section",
           "write_outputs", "STAGE_TITLES", "EXTRA_COLUMNS"]

STAGE_TITLES = {"trace": "Trace kernel", "psf": "Point-spread function",
                "wave": "Wave-optics PSF",
                "wave_search": "VSOTF correction search (7 wavelengths)",
                "acuity": "Predicted acuity (calibrated observer)",
                "refract": "Correction search", "rings": "Ring detection",
                "photo": "Real photograph (rings, exam geometry, surface)",
                "robustness": "Robustness on real photographs (image variants)",
                "distance": "Synthetic exams off the nominal working distance",
                "reconstruct": "Corneal reconstruction",
                "uncertainty": "Reconstruction uncertainty (MCMC)",
                "convolve": "Convolution (HDR scene ⊗ PSF)",
                "render": "Ray tracer (retinal image)", "patient": "Full patient report",
                "startup": "Start-up (whole commands, fresh processes)"}

#: extra per-point columns of each stage's table: (key, header)
EXTRA_COLUMNS = {
    "trace": [("rays_per_s", "rays/s")],
    "psf": [("self_estimate", "own error estimate"), ("geometric_strehl", "geometric Strehl")],
    "refract": [("evaluations", "merit evaluations")],
    "wave_search": [("evaluations", "metric evaluations"), ("rx", "prescription")],
    "acuity": [("logmar", "logMAR"), ("evaluations", "letter sizes evaluated")],
    "rings": [("rms_px", "RMS px"), ("outliers_gt_1px", "outliers > 1 px"),
              ("found_points", "edge points found"), ("found_visible_frac", "visible found"),
              ("wrong_number_frac", "wrong ring number")],
    "photo": [("k1_D", "K1 D"), ("k2_D", "K2 D"), ("working_distance_mm", "distance mm"),
              ("worst_variant", "worst variant")],
    "robustness": [("passed", "variants passing"), ("refused", "refused"),
                   ("unreliable", "unreliable"),
                   ("scale_not_from_aperture", "scale not from the aperture")],
    "distance": [("distance_error_mm", "distance error mm"), ("passed", "exams passing")],
    "reconstruct": [],
    "uncertainty": [("ess", "ESS"), ("cpu_s", "CPU s")],
    "convolve": [("energy_rel_error", "energy error")],
    "render": [("samples_per_px", "samples/px"), ("self_estimate", "own error estimate")],
    "patient": [("cpu_s", "CPU s"), ("k1_err_D", "ΔK1 D"), ("k2_err_D", "ΔK2 D")],
}


def fmt(x) -> str:
    """The report's number format (3 significant digits; exponent outside 1e-3…1e4)."""
    if x is None:
        return "–"
    if isinstance(x, bool):
        return "yes" if x else "no"
    if isinstance(x, int):
        return f"{x:,}"
    if isinstance(x, str):  # a label (e.g. the variant that moved a figure most)
        return x
    x = float(x)
    if not math.isfinite(x):
        return "–"
    a = abs(x)
    if a == 0:
        return "0"
    if 1e-3 <= a < 1e4:
        return f"{x:.{max(0, 2 - math.floor(math.log10(a)))}f}"
    return f"{x:.2e}"


class Context:
    """What the runners share: options, the sections measured so far, the progress hook."""

    def __init__(self, optiland_python: str | None = None, patient_folder=None,
                 on_tick=None) -> None:
        self.optiland_python = optiland_python
        self.patient_folder = patient_folder
        self.sections: dict[str, dict] = {}
        self._on_tick = on_tick

    def tick(self, text: str) -> None:
        """Show what is being measured now (progress bar description)."""
        if self._on_tick is not None:
            self._on_tick(text)


def _cpu_model() -> str:
    try:
        for ln in Path("/proc/cpuinfo").read_text().splitlines():
            if ln.lower().startswith("model name"):
                return ln.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def machine_facts() -> dict:
    """CPU model, cores, versions and the current load average."""
    import numba
    import numpy
    import scipy

    try:
        affinity = len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        affinity = os.cpu_count()
    return {"cpu_model": _cpu_model(), "cores": os.cpu_count(), "cores_usable": affinity,
            "machine": platform.machine(), "system": platform.system(),
            "python": platform.python_version(), "numpy": numpy.__version__,
            "scipy": scipy.__version__, "numba": numba.__version__,
            "numba_threads": int(numba.get_num_threads()),
            "load_average": [round(v, 2) for v in os.getloadavg()]}


def _cpu_now() -> float:
    t = os.times()
    return t.user + t.system + t.children_user + t.children_system


def run_report(budget="quick", *, docs_dir=None, optiland_python: str | None = None,
               only=None, skips=None, progress: bool = True, write: bool = True,
               command: str | None = None, patient_folder=None) -> dict:
    """Measure every stage (``only``: a subset of :data:`~.stages.STAGES` keys) and skip rule
    (``skips``: a subset of :data:`~.skips.SKIPS` keys; default all when ``only`` is None,
    else none), then (``write``) write ``benchmarks.md`` and ``img/bench/*.png`` under
    ``docs_dir``. Returns the dict with every figure."""
    from vrr_clinic.errors import UserError

    from .budget import Budget, get_budget
    from .peers import optiland_python as find_optiland
    from .skips import SKIPS
    from .sweeps import STAGES

    b = budget if isinstance(budget, Budget) else get_budget(str(budget))
    keys = list(STAGES) if only is None else [k for k in STAGES if k in set(only)]
    bad = set(only or ()) - set(STAGES)
    skip_keys = (list(SKIPS) if only is None else []) if skips is None else [
        k for k in SKIPS if k in set(skips)]
    bad |= set(skips or ()) - set(SKIPS)
    if bad:
        raise UserError(f"unknown benchmark section(s) {', '.join(sorted(bad))}; known: "
                        f"{', '.join(STAGES)}; skip rules: {', '.join(SKIPS)}")
    if "cached" in skip_keys and "patient" not in keys:
        skip_keys.remove("cached")
    docs = Path(docs_dir) if docs_dir is not None else Path("docs")
    started = _dt.datetime.now(_dt.UTC)
    facts = machine_facts()
    t0, c0 = time.perf_counter(), _cpu_now()
    res: dict = {"command": command or f"vrr bench all{' --quick' if b.name == 'quick' else ''}",
                 "mode": b.name, "date_utc": started.strftime("%Y-%m-%d %H:%M UTC"),
                 "machine": facts, "load_average_before": facts["load_average"],
                 "sections": [], "skip_rules": [], "failed": []}
    bar, task = None, None
    if progress:
        from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

        from vrr_clinic.cliutil import console

        bar = Progress(TextColumn("{task.description:<48}"), BarColumn(),
                       TextColumn("{task.completed}/{task.total}"), TimeElapsedColumn(),
                       console=console, transient=False)
        bar.start()
        task = bar.add_task("bench all", total=len(keys) + len(skip_keys))

    def tick(text):
        if bar is not None:
            bar.update(task, description=text[:48])

    ctx = Context(find_optiland(optiland_python), patient_folder, tick)
    res["optiland_python"] = ctx.optiland_python
    try:
        for key in keys:
            tick(STAGE_TITLES[key])
            s0, sc0 = time.perf_counter(), _cpu_now()
            try:
                sec = STAGES[key](b, ctx)
            except Exception as exc:  # noqa: BLE001 - one failing stage must not stop the run
                sec = {"key": key, "title": STAGE_TITLES[key], "failed": _one_line(exc),
                       "traceback": traceback.format_exc().splitlines()[-8:]}
                res["failed"].append(key)
            sec["wall_s"] = time.perf_counter() - s0
            sec["cpu_s"] = _cpu_now() - sc0
            pe = sec.get("peer") or {}
            if pe.get("available") and (pe.get("error") or 0) > 0 and (
                    pe.get("ours_error") or 0) > 0:
                pe["error_ratio"] = pe["error"] / pe["ours_error"]
            if bar is not None:
                bar.console.log(f"{STAGE_TITLES[key]}: {sec['wall_s']:.1f} s wall, "
                                f"{sec['cpu_s']:.1f} s CPU"
                                + (f" — FAILED: {sec['failed']}" if sec.get("failed") else ""))
            ctx.sections[key] = sec
            res["sections"].append(sec)
            if bar is not None:
                bar.advance(task)
        for key in skip_keys:
            tick(f"skip rule: {key}")
            s0 = time.perf_counter()
            try:
                rules = SKIPS[key](b, ctx)
                for r in rules:
                    r["key"] = key
                res["skip_rules"].extend(rules)
            except Exception as exc:  # noqa: BLE001
                res["skip_rules"].append({"key": key, "rule": key, "failed": _one_line(exc)})
                res["failed"].append(f"skip:{key}")
            if bar is not None:
                bar.console.log(f"skip rule {key}: {time.perf_counter() - s0:.1f} s wall")
            if bar is not None:
                bar.advance(task)
    finally:
        if bar is not None:
            bar.stop()
    res["wall_s"] = time.perf_counter() - t0
    res["cpu_s"] = _cpu_now() - c0
    res["load_average_after"] = [round(v, 2) for v in os.getloadavg()]
    res["finished_utc"] = _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%d %H:%M UTC")
    if write:
        res["files"] = write_outputs(res, docs)
    return res


def _one_line(exc: BaseException) -> str:
    return f"{type(exc).__name__}: " + " ".join(str(exc).split())[:300]


# --------------------------------------------------------------------------- plots
def plot_section(sec: dict, path: Path) -> None:
    """Log-log time against error of a section's points (default starred, peer as a red
    diamond), written atomically to ``path`` (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from vrr_clinic.atomic_write import atomic_path

    pts = [p for p in sec["points"] if p.get("error") is not None]
    peers = []
    peer = sec.get("peer") or {}
    if peer.get("available") and peer.get("error") is not None:
        peers.append((peer.get("label") or peer.get("name"), peer["seconds"], peer["error"]))
    for p in peer.get("other_points", []):
        if p.get("label") != peer.get("label") and "float64" not in p["label"]:
            peers.append((p["label"], p["seconds"], p["error"]))
    vals = [p["error"] for p in pts] + [e for _, _, e in peers]
    pos = [v for v in vals if v > 0]
    floor = (min(pos) / 10.0) if pos else 1e-12

    def y(v):
        return v if v > 0 else floor

    ordered = sec.get("ordered", True)
    fig, ax = plt.subplots(figsize=(6.4, 4.2) if ordered else (8.6, 4.2), dpi=110)
    if not sec.get("ordered", True):  # categories: one marker each, named in the legend
        marks = "osv^<>phX"
        for i, p in enumerate(pts):
            ax.loglog([p["seconds"]], [y(p["error"])], marks[i % len(marks)], ms=7,
                      label=str(p["label"])[:60])
        pts_lines = []
    else:
        pts_lines = pts
    for s in dict.fromkeys(p["series"] for p in pts_lines):
        ss = [p for p in pts_lines if p["series"] == s]
        ax.loglog([p["seconds"] for p in ss], [y(p["error"]) for p in ss], "o-", ms=5,
                  label=f"vrr-clinic ({s})" if s != "vrr-clinic" else "vrr-clinic")
        for i, p in enumerate(ss):  # alternate above / below: neighbours do not overlap
            ax.annotate(str(p["label"])[:34], (p["seconds"], y(p["error"])), fontsize=6.5,
                        xytext=(4, 3 if i % 2 == 0 else -9), textcoords="offset points")
    ax.margins(x=0.25, y=0.12)
    dft = [p for p in pts if p["default"]]
    if dft:
        ax.loglog([p["seconds"] for p in dft], [y(p["error"]) for p in dft], "*", ms=15,
                  mfc="gold", mec="k", label="default operating point", zorder=5)
    for i, (lab, t, e) in enumerate(peers):
        ax.loglog([t], [y(e)], "D", ms=8, color="tab:red" if i == 0 else "tab:purple",
                  label=f"peer: {lab}"[:60], zorder=6)
    if any(v <= 0 for v in vals):
        ax.axhline(floor, color="0.6", lw=0.8, ls=":")
        ax.text(ax.get_xlim()[0], floor, " error 0 (plotted here)", fontsize=7, va="bottom",
                color="0.4")
    _log_ticks(ax.xaxis, *ax.get_xlim())
    _log_ticks(ax.yaxis, *ax.get_ylim())
    ax.set_xlabel("median wall time (s)")
    import textwrap

    ax.set_ylabel("\n".join(textwrap.wrap(sec["error_name"], 48)[:3]), fontsize=7.5)
    ax.set_title(f"{sec['title']}: time against error", fontsize=10)
    ax.grid(True, which="both", alpha=0.3)
    if ordered:
        ax.legend(fontsize=7, loc="best")
    else:  # many categories: the legend beside the axes, never over a point
        ax.legend(fontsize=6.5, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png")
    plt.close(fig)


def _log_ticks(axis, lo: float, hi: float) -> None:
    """Readable ticks on a log axis: decades when the range spans one, else 1-2-5 steps,
    else four evenly spaced (in log) labelled ticks; never the crowded minor labels."""
    import numpy as np
    from matplotlib import ticker

    lab = ticker.FuncFormatter(lambda v, _: f"{v:.3g}" if 1e-3 <= abs(v) < 1e4 else f"{v:.0e}")
    axis.set_minor_formatter(ticker.NullFormatter())
    if hi / lo >= 100:
        return
    if hi / lo >= 4:
        axis.set_major_locator(ticker.LogLocator(base=10, subs=(1.0, 2.0, 5.0)))
    else:
        axis.set_major_locator(ticker.FixedLocator(np.geomspace(lo, hi, 6)[1:-1]))
        lab = ticker.FuncFormatter(lambda v, _: f"{v:.3g}")
    axis.set_major_formatter(lab)


# --------------------------------------------------------------------------- markdown
def _cell(text) -> str:
    """A markdown table cell: pipes escaped, newlines flattened."""
    return str(text).replace("|", "\\|").replace("\n", " ")


def _row(cells) -> str:
    return "| " + " | ".join(_cell(c) for c in cells) + " |"


def _peer_text(sec: dict) -> str:
    p = sec.get("peer") or {}
    if not p.get("available"):
        name = f"{p['name']}: " if p.get("name") else ""
        return f"Peer: {name}{p.get('note', 'none')}."
    s = (f"Peer, same machine, same run: **{p['name']}** — {p.get('label', '')}: "
         f"{fmt(p['seconds'])} s against vrr-clinic {fmt(p.get('ours_seconds'))} s, "
         f"ratio **{fmt(p.get('ratio'))}×** (peer time ÷ vrr-clinic time)")
    if p.get("cpu_ratio") is not None:
        s += f", CPU-time ratio {fmt(p['cpu_ratio'])}×"
    s += f"; error {fmt(p.get('error'))} against vrr-clinic {fmt(p.get('ours_error'))}"
    if p.get("note"):
        s += f" ({p['note']})"
    return s + "."


def _startup_md(sec: dict) -> list[str]:
    from .startup import markdown_table

    r = sec["startup"]
    out = ["Each command as a user runs it: a new process, in a scratch folder. *Cold*: an "
           "empty numba cache (`NUMBA_CACHE_DIR`) and an empty stage cache, i.e. the first run "
           "after an install, compilation included; *warm*: the same command again, median of "
           f"{r['repeats']}. CPU: user + system of the child, all threads. *jit s*: the "
           "command's own `jit_seconds` (numba compiling or loading cached kernels); "
           "*compiled*: numba functions / signatures the cold run wrote into the empty cache. "
           f"Load average before {', '.join(fmt(v) for v in r['load_average_before'])}, after "
           f"{', '.join(fmt(v) for v in r['load_average_after'])}.", ""]
    return out + markdown_table(r, fmt) + [""] + [f"* {n}" for n in sec.get("notes", [])]


def _section_md(sec: dict, n: int) -> list[str]:
    out = [f"## {n}. {sec['title']}", ""]
    if sec.get("failed"):
        return out + [f"**Not measured in this run — failed:** `{sec['failed']}`", ""]
    if sec["key"] == "startup":
        return out + _startup_md(sec) + [
            f"* Section: {fmt(sec.get('wall_s'))} s wall, {fmt(sec.get('cpu_s'))} s CPU.", ""]
    dft = next((p for p in sec["points"] if p["default"]), None)
    out += [f"* Knob moving along the curve: {sec['knob']}.",
            f"* Error: {sec['error_name']}; reference: {sec['reference']}.",
            "* Default operating point: " + (f"**{dft['label']}** — {fmt(dft['seconds'])} s, "
                                             f"error {fmt(dft['error'])}." if dft else "–"),
            "", _peer_text(sec), ""]
    cols = [c for c in EXTRA_COLUMNS.get(sec["key"], [])
            if any(p.get(c[0]) is not None for p in sec["points"])]
    series = len({p["series"] for p in sec["points"]}) > 1
    head = ["operating point"] + (["series"] if series else []) + ["median s", "error"] + [
        h for _, h in cols]
    out += [_row(head), "|" + "---|" * len(head)]
    for p in sec["points"]:
        lab = f"**{p['label']}** (default)" if p["default"] else p["label"]
        row = [lab] + ([p["series"]] if series else []) + [fmt(p["seconds"]), fmt(p["error"])]
        row += [fmt(p.get(k)) for k, _ in cols]
        out.append(_row(row))
    p = sec.get("peer") or {}
    if p.get("available"):
        out.append(_row([f"peer: {p.get('label', p['name'])}"] + (["–"] if series else [])
                        + [fmt(p["seconds"]), fmt(p.get("error"))] + [""] * len(cols)))
        for q in p.get("other_points", []):
            if q["label"] != p.get("label") and "float64" not in q["label"]:
                out.append(_row([f"peer: {q['label']}"] + (["–"] if series else [])
                                + [fmt(q["seconds"]), fmt(q["error"])] + [""] * len(cols)))
    out += ["", f"![{sec['title']}: time against error](img/bench/{sec['key']}.png)", ""]
    out += [f"* {t}" for t in sec.get("notes", [])]
    for t in sec.get("tables_md", []):  # a stage's own tables (e.g. per image variant)
        out += ["", t, ""]
    out += [f"* Section: {fmt(sec.get('wall_s'))} s wall, {fmt(sec.get('cpu_s'))} s CPU "
            f"(incl. {fmt(sec.get('warmup_s'))} s untimed warm-up: imports, JIT caches).", ""]
    return out


def _skips_md(rules: list[dict]) -> list[str]:
    out = ["## Skip what a scene does not need", "",
           "Each rule run with and without the skip on a scene where it applies, same inputs, "
           "alternating runs (medians). Time saved = without − with; error change = error with "
           "the skip − error without (negative: the skip is also more accurate).", "",
           "| rule | where | case | with skip s | without s | saved | error with | "
           "error without | error change | error measured as |",
           "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rules:
        if r.get("failed"):
            out.append(_row([r["rule"], "–", f"**failed:** `{r['failed']}`"] + ["–"] * 7))
            continue
        out.append(_row([r["rule"], r["where"], r["case"], fmt(r["seconds_with"]),
                         fmt(r["seconds_without"]),
                         f"{fmt(r['saved_s'])} s ({fmt(100 * r['saved_frac'])} %)",
                         fmt(r["error_with"]), fmt(r["error_without"]), fmt(r["error_change"]),
                         r["error_name"]]))
    for r in rules:
        if r.get("vignetted_with") is not None:
            out += ["", f"Exit-pupil sampling: camera rays vignetted "
                    f"{fmt(100 * r['vignetted_with'])} % with the mask against "
                    f"{fmt(100 * r['vignetted_without'])} % over the whole rear element."]
    return out + [""]


def _history_md(docs: Path) -> list[str]:
    frags = sorted(p for p in (docs / "bench").glob("*.md") if p.stem != "history") if (
        docs / "bench").is_dir() else []
    out = ["## History", "",
           "The development log — hand-written, dated measurements taken while each stage was "
           "built, with the commands that took them — stays in `docs/bench/` "
           "([assembled](bench/history.md) by `python benchmarks/assemble_report.py`):", ""]
    out += [f"* [{p.stem}](bench/{p.name})" for p in frags]
    return out + [""]


def markdown(res: dict, docs: Path | None = None) -> str:
    """The whole ``benchmarks.md`` from a :func:`run_report` result."""
    m = res["machine"]
    lines = ["# Benchmarks", "",
             "<!-- generated by `vrr bench all`; do not edit by hand (edits are overwritten) -->",
             "",
             "Run time against error for every stage, the default operating point, the peer "
             "measured side by side in the same run, and the skip rules. Every figure on this "
             "page was measured by the command below in one run; regenerate with it "
             "(see [benchmarking.md](benchmarking.md)).", "",
             f"* Command: `{res['command']}` ({res['mode']} mode)",
             f"* Date: {res['date_utc']} – {res.get('finished_utc', '?')}; total "
             f"{fmt(res['wall_s'])} s wall, {fmt(res['cpu_s'])} s CPU (all threads and child "
             "processes)",
             f"* Machine: {m['cpu_model']}, {m['cores']} cores ({m['cores_usable']} usable), "
             f"{m['machine']} {m['system']}; numba threads {m['numba_threads']}",
             "* Load average (1, 5, 15 min) before: "
             f"{', '.join(fmt(v) for v in res['load_average_before'])}; "
             f"after: {', '.join(fmt(v) for v in res['load_average_after'])}",
             f"* Python {m['python']}, numpy {m['numpy']}, scipy {m['scipy']}, numba {m['numba']}"]
    if res.get("failed"):
        lines.append(f"* **Failed sections:** {', '.join(res['failed'])}")
    lines += ["", "## Summary", "",
              "| stage | knob | default point | median s | error | peer | "
              "peer ÷ vrr-clinic: time, error |",
              "|---|---|---|---|---|---|---|"]
    for n, sec in enumerate(res["sections"], 1):
        if sec.get("failed"):
            lines.append(f"| {sec['title']} | – | failed | – | – | – | – |")
            continue
        if sec["key"] == "startup":
            lines.append(_row([f"[{sec['title']}](#{_anchor(n, sec)})", "–",
                               "see the section", "–", "–", "none", "–"]))
            continue
        d = next((p for p in sec["points"] if p["default"]), None)
        p = sec.get("peer") or {}
        peer = p.get("name") if p.get("available") else (
            "not installed" if p.get("name") else "none")
        lines.append(_row([f"[{sec['title']}](#{_anchor(n, sec)})", sec["knob"].split(" (")[0],
                           d["label"] if d else "–", fmt(d["seconds"] if d else None),
                           fmt(d["error"] if d else None), peer,
                           (f"{fmt(p.get('ratio'))}×, {fmt(p.get('error_ratio'))}×"
                            if p.get("available") else "–")]))
    lines.append("")
    for i, sec in enumerate(res["sections"], 1):
        lines += _section_md(sec, i)
    if res.get("skip_rules"):
        lines += _skips_md(res["skip_rules"])
    lines += _history_md(docs) if docs is not None else []
    return "\n".join(lines).rstrip() + "\n"


def _anchor(n: int, sec: dict) -> str:
    """GitHub's anchor of the heading ``## n. title``."""
    import re

    t = f"{n}. {sec['title']}".lower()
    return re.sub(r"[^a-z0-9 \-]", "", t).replace(" ", "-")


def write_outputs(res: dict, docs: Path) -> list[str]:
    """Write the PNGs and ``benchmarks.md`` (each atomically); return the paths written."""
    from vrr_clinic.atomic_write import atomic_path

    files = []
    img = docs / "img" / "bench"
    img.mkdir(parents=True, exist_ok=True)
    for sec in res["sections"]:
        if sec.get("failed") or not sec.get("points"):
            continue
        path = img / f"{sec['key']}.png"
        plot_section(sec, path)
        files.append(str(path))
    text = markdown(res, docs)
    with atomic_path(docs / "benchmarks.md") as tmp:
        tmp.write_text(text, encoding="utf-8")
    files.append(str(docs / "benchmarks.md"))
    return files
