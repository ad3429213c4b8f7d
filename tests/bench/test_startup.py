"""The start-up benchmark runs commands in fresh processes and reads their JSON."""

from vrr_clinic.bench.report import fmt, markdown
from vrr_clinic.bench.startup import markdown_table, run_startup


def test_fresh_process_cases_and_table():
    res = run_startup(repeats=1, only=["help", "eye_info"])
    rows = {r["key"]: r for r in res["rows"]}
    assert set(rows) == {"help", "eye_info"}
    for r in rows.values():
        assert r["cold"]["exit"] == 0 and r["warm"]["exit"] == 0 and "failed" not in r
        assert r["cold"]["wall_s"] > 0 and r["warm"]["cpu_s"] > 0
        # neither command touches a kernel: nothing was compiled into the empty cache
        assert r["compiled_functions"] == 0
    assert rows["eye_info"]["target_s"] == 0.8 and rows["help"]["target_s"] is None
    table = markdown_table(res, fmt)
    assert len(table) == 4 and "`vrr eye info navarro`" in table[3]
    sec = {"key": "startup", "title": "Start-up", "startup": res,
           "points": [], "notes": [], "wall_s": 1.0, "cpu_s": 1.0}
    doc = {"machine": {"cpu_model": "x", "cores": 2, "cores_usable": 2, "machine": "x",
                       "system": "x", "numba_threads": 2, "python": "3", "numpy": "2",
                       "scipy": "1", "numba": "0"}, "command": "vrr bench all", "mode": "tiny",
           "date_utc": "d", "wall_s": 1.0, "cpu_s": 1.0, "load_average_before": [0, 0, 0],
           "load_average_after": [0, 0, 0], "sections": [sec], "skip_rules": []}
    text = markdown(doc)
    assert "## 1. Start-up" in text and "`vrr eye info navarro`" in text


def test_first_trace_is_judged_against_the_warm_one():
    """The trace's target is a ratio: cold wall at most 3 x the warm wall."""
    from vrr_clinic.bench.startup import RATIO_TARGETS

    assert RATIO_TARGETS["trace"] == 3.0
    rows = []
    for cold, warm in ((2.9, 1.0), (31.0, 1.0)):
        rows.append({"key": "trace", "command": "vrr trace x", "target_s": None,
                     "target_ratio": 3.0, "cold": {"wall_s": cold, "cpu_s": cold},
                     "warm": {"wall_s": warm, "cpu_s": warm}, "cold_over_warm": cold / warm,
                     "meets_target": cold / warm <= 3.0})
    table = markdown_table({"rows": rows}, fmt)
    assert table[2].endswith("cold ≤ 3.00 × warm: met |")
    assert table[3].endswith("cold ≤ 3.00 × warm: **missed** |")


def test_compile_profile_lines_under_the_table():
    """A first run that compiled gets one line naming where its compile CPU went; a command
    that compiled nothing gets none."""
    from vrr_clinic.bench.startup import compile_lines

    rows = [{"key": "help", "command": "vrr --help", "target_s": None, "meets_target": None,
             "cold": {"wall_s": 0.3, "cpu_s": 0.3}, "warm": {"wall_s": 0.3, "cpu_s": 0.3}},
            {"key": "trace", "command": "vrr trace x", "target_s": None, "target_ratio": 3.0,
             "meets_target": False, "cold_over_warm": 9.0,
             "cold": {"wall_s": 9.0, "cpu_s": 9.0, "compile_cpu_s": 7.5,
                      "compile_top": [["vrr_clinic.render.integrator._render_chunk", 2.5],
                                      ["numba.np.arrayobj.ol_np_empty.<locals>.impl", 0.3]]},
             "warm": {"wall_s": 1.0, "cpu_s": 1.0}}]
    lines = compile_lines({"rows": rows}, fmt)
    assert lines[0] == "" and len(lines) == 2
    assert lines[1].startswith("* First `vrr trace x`: 7.50 s of compile CPU")
    assert "`render.integrator._render_chunk` 2.50" in lines[1]
    assert compile_lines({"rows": rows[:1]}, fmt) == []
    table = markdown_table({"rows": rows}, fmt)
    assert table[-1] == lines[1] and table[-2] == ""
