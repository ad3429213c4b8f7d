#!/usr/bin/env python3
"""Generate the API reference (``docs/api/*.md``) from the docstrings of ``vrr_clinic``.

Usage::

    python docs/gen_api.py                 # rewrite docs/api/ in place
    python docs/gen_api.py --out DIR       # write somewhere else (the test does this)
    python docs/gen_api.py --check         # exit 1 if docs/api/ is not up to date

Standard library only (``ast``, ``importlib``, ``inspect``). Every module of the package is
imported (which is what users do too; heavy optional libraries are imported inside the
functions that use them, so this is cheap) and documented with:

* the module docstring;
* every public class and function: its signature, the first paragraph of its docstring and,
  when there is more, the full docstring; public methods and properties of classes likewise;
* the module's public constants (names only, with their type and a short value).

"Public" means: listed in the module's ``__all__`` if it has one, else every name that does
not start with an underscore and is *defined* in that module (re-exports are documented where
they are defined). numba-compiled functions are documented from their Python source
(``py_func``). The output is deterministic: modules sorted by name, members in source order,
memory addresses removed from default values.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import importlib
import inspect
import re
import sys
from pathlib import Path

PACKAGE = "vrr_clinic"
ROOT = Path(__file__).resolve().parents[1]
DEFAULT_OUT = ROOT / "docs" / "api"

_ADDR = re.compile(r" at 0x[0-9a-fA-F]+")
_SCALARS = (bool, int, float, str)


# ----------------------------------------------------------------------------- discovery

def module_names(package_dir: Path = ROOT / PACKAGE) -> list[str]:
    """All importable module names of the package, from the file tree, sorted."""
    names = []
    for path in sorted(package_dir.rglob("*.py")):
        rel = path.relative_to(package_dir.parent).with_suffix("")
        parts = list(rel.parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        if any(p.startswith("_") and p != "__init__" for p in parts[1:]):
            continue
        if any(not p.isidentifier() for p in parts):
            continue
        names.append(".".join(parts))
    return sorted(set(names))


def _source_order(module) -> dict[str, int]:
    """Line number of each top-level definition or assignment in the module's source."""
    try:
        tree = ast.parse(Path(inspect.getsourcefile(module)).read_text(encoding="utf-8"))
    except (OSError, TypeError, SyntaxError):
        return {}
    order: dict[str, int] = {}
    for node in tree.body:
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            order.setdefault(node.name, node.lineno)
        elif isinstance(node, (ast.Assign, ast.AnnAssign)):
            targets = node.targets if isinstance(node, ast.Assign) else [node.target]
            for t in targets:
                if isinstance(t, ast.Name):
                    order.setdefault(t.id, node.lineno)
    return order


def _unwrap(obj):
    """A numba dispatcher documents as its Python function, an ``lru_cache`` as its own."""
    py = getattr(obj, "py_func", None)
    if py is not None and inspect.isfunction(py):
        return py, True
    wrapped = getattr(obj, "__wrapped__", None)
    if wrapped is not None and inspect.isfunction(wrapped) and not inspect.isfunction(obj) \
            and not inspect.isclass(obj):
        return wrapped, False
    return obj, False


class _Raw(str):
    """An annotation string shown as written (``x: float``, not ``x: 'float'``)."""

    def __repr__(self) -> str:
        return str(self)


def _raw_annotations(sig: inspect.Signature) -> inspect.Signature:
    def fix(a):
        return _Raw(a) if isinstance(a, str) else a
    params = [p.replace(annotation=fix(p.annotation)) for p in sig.parameters.values()]
    return sig.replace(parameters=params, return_annotation=fix(sig.return_annotation))


def _defined_here(obj, modname: str) -> bool:
    obj, _ = _unwrap(obj)
    return getattr(obj, "__module__", None) == modname


def public_members(module) -> list[tuple[str, object]]:
    """(name, object) of the module's public members in source order."""
    modname = module.__name__
    explicit = getattr(module, "__all__", None)
    if explicit is not None:
        names = [n for n in explicit if hasattr(module, n)]
    else:
        names = [n for n in vars(module) if not n.startswith("_")]
    out = []
    for name in names:
        obj = getattr(module, name)
        if inspect.ismodule(obj):
            continue
        kind = _kind(obj)
        if explicit is None:
            if kind == "constant":
                continue  # constants without __all__: not part of the documented API
            if not _defined_here(obj, modname):
                continue  # imported names are documented where they are defined
        out.append((name, obj))
    order = _source_order(module)
    out.sort(key=lambda item: (order.get(item[0], 10**9), item[0]))
    return out


def _kind(obj) -> str:
    obj, _ = _unwrap(obj)
    if inspect.isclass(obj):
        return "class"
    if inspect.isfunction(obj) or inspect.isbuiltin(obj):
        return "function"
    return "constant"


# ----------------------------------------------------------------------------- rendering

def clean(text: str) -> str:
    """Remove memory addresses (non-deterministic) from a repr or signature."""
    return _ADDR.sub("", text)


def signature(name: str, obj) -> str:
    """``name(params) -> ret`` or ``name(...)`` when no signature can be read."""
    target, _ = _unwrap(obj)
    try:
        sig = _raw_annotations(inspect.signature(target))
    except (TypeError, ValueError):
        return f"{name}(...)"
    return clean(f"{name}{sig}").replace(" -> None", "") if inspect.isclass(target) \
        else clean(f"{name}{sig}")


def own_doc(obj) -> str | None:
    """The object's own docstring (not inherited, not a dataclass's generated one)."""
    target, _ = _unwrap(obj)
    if isinstance(target, property):
        doc = target.__doc__ or (target.fget.__doc__ if target.fget else None)
    elif inspect.isclass(target):
        doc = target.__dict__.get("__doc__")
        if doc and dataclasses.is_dataclass(target) and doc.startswith(target.__name__ + "("):
            doc = None  # dataclasses generate "Name(field, ...)" when there is no docstring
    else:
        doc = getattr(target, "__doc__", None)
    if not doc or not doc.strip():
        return None
    return inspect.cleandoc(doc)


def first_paragraph(doc: str) -> str:
    """The docstring up to its first blank line, joined into one line."""
    para = doc.strip().split("\n\n", 1)[0]
    return " ".join(line.strip() for line in para.splitlines())


def _doc_block(doc: str | None, level_note: str) -> list[str]:
    if doc is None:
        return [f"*No docstring.*{level_note}", ""]
    lines = [first_paragraph(doc), ""]
    if "\n\n" in doc.strip():
        lines += ["```text", doc.strip(), "```", ""]
    return lines


def _class_members(cls) -> list[tuple[str, object, str]]:
    """Public methods / properties defined on the class itself, in source order."""
    members = []
    for name, raw in cls.__dict__.items():
        if name.startswith("_"):
            continue
        if isinstance(raw, property):
            members.append((name, raw, "property"))
        elif isinstance(raw, staticmethod):
            members.append((name, raw.__func__, "staticmethod"))
        elif isinstance(raw, classmethod):
            members.append((name, raw.__func__, "classmethod"))
        elif inspect.isfunction(raw) or hasattr(raw, "py_func"):
            members.append((name, raw, "method"))
    return members


def _short_value(obj) -> str:
    if isinstance(obj, _SCALARS):
        text = repr(obj)
    elif isinstance(obj, (tuple, list)) and all(isinstance(v, _SCALARS) for v in obj):
        text = repr(obj)
    elif isinstance(obj, dict) and all(isinstance(k, _SCALARS) and isinstance(v, _SCALARS)
                                       for k, v in obj.items()):
        text = repr(obj)
    else:
        return ""
    text = clean(text)
    return text if len(text) <= 160 else text[:157] + "..."


def render_module(module) -> tuple[str, list[str], list[str]]:
    """Markdown of one module, the anchors it defines, and its undocumented objects."""
    modname = module.__name__
    out = [f"# `{modname}`", ""]
    mdoc = own_doc(module)
    out += [mdoc, ""] if mdoc else ["*No module docstring.*", ""]
    src = inspect.getsourcefile(module)
    if src:
        out += [f"Source: `{Path(src).resolve().relative_to(ROOT).as_posix()}`", ""]
    entries: list[str] = []
    missing: list[str] = []
    if mdoc is None:
        missing.append(modname)
    members = public_members(module)
    consts = [(n, o) for n, o in members if _kind(o) == "constant"]
    classes = [(n, o) for n, o in members if _kind(o) == "class"]
    funcs = [(n, o) for n, o in members if _kind(o) == "function"]

    if classes:
        out += ["## Classes", ""]
        for name, cls in classes:
            entries.append(name)
            out += [f"### class `{name}`", "", "```python", signature(name, cls), "```", ""]
            doc = own_doc(cls)
            if doc is None:
                missing.append(f"{modname}.{name}")
            out += _doc_block(doc, "")
            for mname, mobj, mkind in _class_members(cls):
                entries.append(f"{name}.{mname}")
                label = "" if mkind == "method" else f" ({mkind})"
                out += [f"#### `{name}.{mname}`{label}", ""]
                if mkind != "property":
                    out += ["```python", signature(mname, mobj), "```", ""]
                mdoc_ = own_doc(mobj)
                if mdoc_ is None:
                    missing.append(f"{modname}.{name}.{mname}")
                out += _doc_block(mdoc_, "")
    if funcs:
        out += ["## Functions", ""]
        for name, fn in funcs:
            entries.append(name)
            _, jitted = _unwrap(fn)
            note = " (numba-compiled)" if jitted else ""
            out += [f"### `{name}`{note}", "", "```python", signature(name, fn), "```", ""]
            doc = own_doc(fn)
            if doc is None:
                missing.append(f"{modname}.{name}")
            out += _doc_block(doc, "")
    if consts:
        out += ["## Constants", "", "| name | type | value |", "|---|---|---|"]
        for name, obj in consts:
            entries.append(name)
            val = _short_value(obj).replace("|", "\\|")
            out.append(f"| `{name}` | `{type(obj).__name__}` | {'`' + val + '`' if val else ''} |")
        out.append("")
    return "\n".join(out).rstrip() + "\n", entries, missing


def generate(out_dir: Path) -> dict[str, object]:
    """Write one page per module plus ``index.md`` into ``out_dir``; return a summary."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    if str(ROOT) not in sys.path:
        sys.path.insert(0, str(ROOT))
    pages: dict[str, str] = {}
    entries: dict[str, list[str]] = {}
    missing: list[str] = []
    summaries: dict[str, str] = {}
    for name in module_names():
        try:
            module = importlib.import_module(name)
        except Exception as exc:  # a module that does not import cannot be documented
            raise RuntimeError(f"gen_api: cannot import {name}: {exc}") from exc
        text, ents, miss = render_module(module)
        pages[f"{name}.md"] = text
        entries[name] = ents
        missing += miss
        doc = own_doc(module)
        summaries[name] = first_paragraph(doc) if doc else ""
    idx = ["# API reference", "",
           "Generated from the docstrings by `python docs/gen_api.py`; do not edit by hand "
           "(`tests/test_docs_api.py` fails when these pages are stale).", "",
           "| module | summary | public objects |", "|---|---|---|"]
    for mod in sorted(entries, key=lambda m: m.split(".")):  # a package before its modules
        name = f"{mod}.md"
        summ = summaries[mod].replace("|", "\\|")
        idx.append(f"| [`{mod}`]({name}) | {summ} | {len(entries[mod])} |")
    idx += ["", f"## Public objects without a docstring ({len(missing)})", ""]
    idx += [f"* `{m}`" for m in missing] or ["None."]
    pages["index.md"] = "\n".join(idx).rstrip() + "\n"
    for old in out_dir.glob("*.md"):
        if old.name not in pages:
            old.unlink()
    for fname, text in sorted(pages.items()):
        (out_dir / fname).write_text(text, encoding="utf-8")
    return {"pages": len(pages), "entries": entries, "missing": missing}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT, help="output folder")
    ap.add_argument("--check", action="store_true",
                    help="compare a fresh generation with --out instead of writing it")
    args = ap.parse_args(argv)
    if args.check:
        import tempfile
        with tempfile.TemporaryDirectory() as tmp:
            generate(Path(tmp))
            fresh = {p.name: p.read_text(encoding="utf-8") for p in Path(tmp).glob("*.md")}
        have = {p.name: p.read_text(encoding="utf-8") for p in Path(args.out).glob("*.md")}
        stale = sorted(n for n in fresh.keys() | have.keys() if fresh.get(n) != have.get(n))
        for n in stale:
            print(f"stale: {n}", file=sys.stderr)
        return 1 if stale else 0
    res = generate(args.out)
    print(f"wrote {res['pages']} pages to {args.out}; "
          f"{len(res['missing'])} public objects without a docstring", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
