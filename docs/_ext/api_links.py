"""Sphinx extension: autodoc and cross-reference fixes for a package that re-exports names.

hybridsmm documents its public names where users import them (``hybridsmm.control.lqr``,
the function), while its docstrings also refer to the defining modules
(``hybridsmm.control.lqr.lqr``) or to top-level re-exports (``hybridsmm.from_urdf``). This
extension

* resolves a Python cross-reference that Sphinx cannot find to the documented object that
  *is* the same Python object under another name (re-exports in either direction), or,
  for an unqualified name, to the only documented object of that name;
* gives a constant documented under a re-exported name the ``#:`` comment of the module
  that defines it, and never the docstring of its type (``dict``, ``tuple``, ...);
* leaves out ``forward`` methods without a docstring of their own (they would inherit
  PyTorch's generic text);
* shows a class's public bases instead of private ones (``_Tracking`` → its bases), and
  leaves ``abc.ABC`` out;
* keeps napoleon from reading prose as types: Google entries that name several arguments
  (``q, v: ...``) or a unit (``dt [s]: ...``) are split into one entry per argument, and a
  property docstring that opens with ``Some phrase: ...`` keeps its phrase.
"""

from __future__ import annotations

import abc
import importlib
import inspect
import re
import sys

from sphinx.application import Sphinx
from sphinx.pycode import ModuleAnalyzer

_ROOT = "hybridsmm"


def _resolve_object(path: str):
    """The object named ``a.b.c``: an attribute of the longest importable module prefix
    (so ``pkg.lqr`` is the function ``lqr`` that ``pkg`` binds, not the module), else the
    module ``a.b.c`` itself."""
    parts = path.split(".")
    for i in range(len(parts) - 1, 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:i]))
        except ImportError:
            continue
        try:
            for attr in parts[i:]:
                obj = getattr(obj, attr)
        except AttributeError:
            break
        return obj
    try:
        return importlib.import_module(path)
    except ImportError:
        return None


def attribute_doc(modname: str, name: str, obj) -> list[str]:
    """The ``#:`` comment (or following string) of ``name`` in the module defining ``obj``.

    Looks in ``modname`` and every loaded module below it that binds ``name`` to ``obj``.
    """
    for mod in [modname, *sorted(m for m in sys.modules if m.startswith(modname + "."))]:
        module = sys.modules.get(mod)
        if module is None or getattr(module, name, None) is not obj:
            continue
        try:
            docs = ModuleAnalyzer.for_module(mod).find_attr_docs()
        except Exception:  # a module without source: try the next one
            continue
        if ("", name) in docs:
            return list(docs[("", name)])
    return []


def _docstring(app, what, name, obj, options, lines) -> None:
    if what not in ("data", "attribute"):
        return
    doc = getattr(type(obj), "__doc__", None)  # a slot descriptor's type may hold a non-str
    own = inspect.cleandoc(doc) if isinstance(doc, str) else ""
    if lines and own and "\n".join(lines).strip() == own.strip():
        lines.clear()
    if not lines and what == "data" and "." in name:
        modname, attr = name.rsplit(".", 1)
        lines.extend(attribute_doc(modname, attr, obj))


_SECTIONS = {
    "args:",
    "arguments:",
    "parameters:",
    "attributes:",
    "keyword args:",
    "keyword arguments:",
    "other parameters:",
}
_NAME = re.compile(r"^(\*{0,2}\w+)\s*(\[[^\]]*\])?$")


def _split_entry(line: str) -> list[str] | None:
    """``q, v: text`` -> ``q: text``, ``v: text``; ``dt [s]: text`` -> ``dt: [s] text``."""
    indent = line[: len(line) - len(line.lstrip())]
    head, colon, rest = line.strip().partition(":")
    if not colon or "`" in head or "(" in head:
        return None
    names = [_NAME.match(part.strip()) for part in head.split(",")]
    if not all(names) or (len(names) == 1 and names[0].group(2) is None):
        return None
    out = []
    for m in names:
        unit = f"{m.group(2)} " if m.group(2) else ""
        out.append(f"{indent}{m.group(1)}: {unit}{rest.strip()}".rstrip())
    return out


def _split_fields(app, what, name, obj, options, lines) -> None:
    """Before napoleon: one entry per argument in Google sections.

    napoleon reads ``q, v: ...`` or ``dt [s]: ...`` as a name with a type, which renders
    as nonsense; split such entries (each keeps the whole description, continuation
    lines included) and move the unit into the description.
    """
    out: list[str] = []
    i, n = 0, len(lines)
    while i < n:
        line = lines[i]
        out.append(line)
        i += 1
        if line.strip().lower() not in _SECTIONS:
            continue
        head = len(line) - len(line.lstrip())
        entry_indent = None
        while i < n:
            first = lines[i]
            indent = len(first) - len(first.lstrip())
            if first.strip() and indent <= head:
                break
            if not first.strip() or (entry_indent is not None and indent > entry_indent):
                out.append(first)
                i += 1
                continue
            entry_indent = indent if entry_indent is None else entry_indent
            j = i + 1
            while j < n and (
                not lines[j].strip() or len(lines[j]) - len(lines[j].lstrip()) > indent
            ):
                j += 1
            while j > i + 1 and not lines[j - 1].strip():
                j -= 1  # trailing blank lines end the section, not the entry
            more = lines[i + 1 : j]
            split = _split_entry(first)
            for entry in split or [first]:
                out.append(entry)
                out.extend(more)
            i = j
    lines[:] = out


_PHRASE = re.compile(r"^:type: (.+)$")


def _is_phrase(text: str) -> bool:
    """A prose fragment rather than a type (``int``, ``list[str]``, ``float | None``)."""
    bare = re.sub(r"\[[^\]]*\]", "", text)
    return bool(re.search(r"[A-Za-z]\s+[A-Za-z]", bare.replace(" | ", "|"))) or "->" in text


def _restore_phrases(app, what, name, obj, options, lines) -> None:
    """After napoleon: a property docstring like ``"Stable identifier: the grid ..."`` was
    read as type ``Stable identifier``; put the phrase back at the start of the text."""
    if what not in ("attribute", "property", "data"):
        return
    for k, line in enumerate(lines):
        m = _PHRASE.match(line)
        if m and _is_phrase(m.group(1)):
            del lines[k]
            if k > 0 and not lines[k - 1].strip():
                del lines[k - 1]
            first = next((j for j, text in enumerate(lines) if text.strip()), None)
            if first is not None:
                lines[first] = f"{m.group(1)}: {lines[first].lstrip()}"
            return


def _skip(app, what, name, obj, skip, options):
    if what == "class" and name == "forward" and getattr(obj, "__doc__", None) is None:
        return True
    return None


def _public_bases(app, name, obj, options, bases: list) -> None:
    out = []
    for base in bases:
        stack = [base]
        while stack:
            b = stack.pop(0)
            if getattr(b, "__name__", "").startswith("_") and b is not object:
                stack[:0] = [x for x in b.__bases__ if x is not object]
            elif b is abc.ABC:
                continue
            elif b not in out:
                out.append(b)
    bases[:] = out or [object]


def _guesses(target: str, module: str | None) -> list[str]:
    """Absolute names ``target`` may mean: itself, or relative to the current module and
    each of its parent packages."""
    if target.startswith(_ROOT + ".") or target == _ROOT:
        return [target]
    parts = (module or "").split(".") if module else []
    return [".".join([*parts[:i], target]) for i in range(len(parts), 0, -1)]


def _missing_reference(app, env, node, contnode):
    if node.get("refdomain") != "py":
        return None
    domain = env.get_domain("py")
    target = node["reftarget"].lstrip("~.")
    name = target.rsplit(".", 1)[-1]
    candidates = [  # canonical aliases (``:canonical:`` of re-exported classes) left out
        full
        for full, entry in domain.objects.items()
        if full.rsplit(".", 1)[-1] == name and not entry.aliased
    ]
    if not candidates:
        return None
    chosen = None
    for guess in _guesses(target, node.get("py:module")):
        obj = _resolve_object(guess)
        if obj is None:
            continue
        same = [c for c in candidates if _resolve_object(c) is obj]
        if len(same) == 1:
            chosen = same[0]
            break
    if chosen is None and "." not in target and len(candidates) == 1:
        chosen = candidates[0]  # an unqualified name documented exactly once
    if chosen is None:
        return None
    return domain.resolve_xref(
        env, node["refdoc"], app.builder, node["reftype"], chosen, node, contnode
    )


def setup(app: Sphinx) -> dict:
    """Connect the hooks."""
    app.connect("autodoc-process-docstring", _split_fields, priority=400)  # before napoleon
    app.connect("autodoc-process-docstring", _docstring)
    app.connect("autodoc-process-docstring", _restore_phrases, priority=600)  # after it
    app.connect("autodoc-skip-member", _skip)
    app.connect("autodoc-process-bases", _public_bases)
    app.connect("missing-reference", _missing_reference)
    return {"version": "1.0", "parallel_read_safe": True, "parallel_write_safe": True}
