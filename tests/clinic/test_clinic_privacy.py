"""Privacy: every output of a de-identified cohort - the CSV export, the summary PDF's text,
the keys of the raw database's failed rows and the logs - is free of the records' names and
dates, even when a name sits in a folder name and a name and a birth date were typed into
fields (rejected values), and the cohort is listed through a symlink and '..'."""

from __future__ import annotations

import os
import re
import sqlite3
import subprocess
import sys

from tests.support.clinic import variant

NAMES = ("Jane", "Doe", "Richard", "Roe", "Mary", "Major")
DATES = ("2025-03-14", "1957-08-23")
IDS = ("P-0001", "P-0002")
KEY = "a-de-identification-key-for-the-test"


def _vrr(*args, cwd, env):
    return subprocess.run([sys.executable, "-m", "vrr_clinic.cli", *map(str, args)],
                          capture_output=True, text=True, cwd=str(cwd), env=env, timeout=900)


def test_deidentified_outputs_hold_no_names_dates_or_ids(tmp_path, cache_dir):
    data = tmp_path / "data"
    variant(data, "Jane_Doe", pid="P-0001", date="2025-03-14")
    variant(data, "Richard_Roe", pid="P-0002", date="2025-03-14",  # rejected values
            edit=lambda t: t.replace("age_years = 34", 'age_years = "Richard Roe"')
            .replace('sex = "F"', 'sex = "1957-08-23"'))
    variant(data, "Mary_Major", edit=lambda t: t.replace(  # the id does not parse
        'id = "DEMO-0001"', 'id = "Mary Major 1957-08-23"'))
    (tmp_path / "Doe_family").symlink_to(data, target_is_directory=True)
    lst = tmp_path / "cohort.csv"
    lst.write_text("path\nDoe_family/Jane_Doe\ndata/../data/Richard_Roe\n"
                   f"{data / 'Mary_Major'}\n")
    env = {k: v for k, v in os.environ.items() if k != "VRR_LOG_FILE"}
    env["VRR_DEID_KEY"] = KEY
    log_dir = cache_dir / "logs"
    before = {p: p.stat().st_size for p in log_dir.glob("*")} if log_dir.exists() else {}
    db = tmp_path / "out" / "results.sqlite"
    r = _vrr("cohort", "run", lst, "--db", db, "--quality", "draft", "--cache-dir", cache_dir,
             "--json", cwd=tmp_path, env=env)
    assert r.returncode == 0, r.stderr[-1500:]
    r = _vrr("cohort", "export", db, "-o", tmp_path / "out" / "deid.csv", "--deidentify",
             cwd=tmp_path, env=env)
    assert r.returncode == 0, r.stderr
    r = _vrr("cohort", "summary", db, "-o", tmp_path / "out" / "deid.pdf", "--deidentify",
             cwd=tmp_path, env=env)
    assert r.returncode == 0, r.stderr

    outputs = {"csv": (tmp_path / "out" / "deid.csv").read_text(),
               "summary": subprocess.run(["pdftotext", str(tmp_path / "out" / "deid.pdf"),
                                          "-"], capture_output=True, text=True,
                                         check=True).stdout}
    # the logs follow --cache-dir (nothing under ./.vrr-cache) and hold no values
    assert not (tmp_path / ".vrr-cache").exists()
    logs = sorted(log_dir.glob("*.log"))
    assert logs, "no log under the --cache-dir"
    outputs["log"] = "".join(p.read_bytes()[before.get(p, 0):].decode() for p in logs)
    assert "failed: bad_type patient.age_years" in outputs["log"] or \
        "failed: bad_choice patient.sex" in outputs["log"]
    con = sqlite3.connect(str(db))
    failed = con.execute("SELECT record_key, patient_id, log_tag FROM results WHERE status = "
                         "'failed'").fetchall()
    statuses = sorted(r[0] for r in con.execute("SELECT status FROM results"))
    con.close()
    assert statuses == ["failed", "failed", "ok"]
    outputs["raw failed keys"] = " ".join(str(v) for row in failed for v in row)
    for what, text in outputs.items():
        raw = what == "raw failed keys"  # the raw database keeps the record's own id and
        for word in NAMES + (() if raw else DATES + IDS):  # date, never a folder name
            # a name as a word ("Mary", "Mary_Major"; not the "mary" of "summary")
            hit = re.search(rf"(?<![a-z]){re.escape(word.lower())}(?![a-z])", text.lower())
            around = "" if hit is None else text[max(0, hit.start() - 40):hit.end() + 40]
            assert hit is None, f"{word!r} in the {what}: ...{around!r}"
    # the failures are there, as codes and field names
    assert "bad_type" in outputs["csv"] and "patient.age_years" in outputs["csv"]
    assert "bad_id" in outputs["csv"] and "patient.id" in outputs["csv"]
    flat = " ".join(outputs["summary"].split())
    assert "bad_type: patient.age_years" in flat and "2 failed" in flat
