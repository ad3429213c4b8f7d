"""The numba cache guard purges stale cache files when any numba module's source changes."""

from vrr_clinic._jitcache import ensure_fresh, fingerprint

SRC = "from numba import njit\n@njit(cache=True)\ndef f(): return {}\n"


def _tree(tmp_path):
    (tmp_path / "a").mkdir()
    (tmp_path / "a" / "__pycache__").mkdir()
    (tmp_path / "a" / "k.py").write_text(SRC.format(1))
    (tmp_path / "a" / "plain.py").write_text("X = 1\n")
    nbi = tmp_path / "a" / "__pycache__" / "k.f-2.py311.nbi"
    nbi.write_bytes(b"index")
    return nbi


def test_purges_once_then_keeps_the_cache(tmp_path):
    nbi = _tree(tmp_path)
    marker = tmp_path / "__pycache__" / "m.sha256"
    assert ensure_fresh(tmp_path, marker) and not nbi.exists()  # first run: unknown state
    nbi.write_bytes(b"index")
    assert not ensure_fresh(tmp_path, marker) and nbi.exists()  # unchanged sources: kept
    (tmp_path / "a" / "plain.py").write_text("X = 2\n")  # not a numba module: kept
    assert not ensure_fresh(tmp_path, marker) and nbi.exists()
    (tmp_path / "a" / "k.py").write_text(SRC.format(2))
    assert ensure_fresh(tmp_path, marker) and not nbi.exists()  # kernel source changed
    assert marker.read_text().strip() == fingerprint(tmp_path)
