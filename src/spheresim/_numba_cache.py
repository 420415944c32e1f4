"""numba's on-disk cache, keyed on every source a compiled function can contain.

numba keys a cached function (``@njit(cache=True)``) on the content of its own file alone. The
machine code it stores also holds every compiled function it calls from other modules (they are
linked or inlined into it), so after an edit of such a module — a ``git pull``, an upgrade over
an old install, a developer's change to a law — the old code of the callee would run, silently.
For the laws of a machine that carries a person that is not acceptable.

:func:`install` puts locators in front of numba's own for the files under given roots (the
``spheresim`` package itself, from ``spheresim/__init__.py``, before any compiled function is
defined): they store the caches where numba would (the ``NUMBA_CACHE_DIR``, the module's
``__pycache__``, or the user-wide cache) but key them on the content of the function's file
*and* of every module under the root that this file imports, transitively, read from its import
statements. An edit anywhere in that closure makes numba recompile; nothing else changes.

This uses numba's locator classes (``numba.core.caching``), which are not a public API: if they
are missing, :func:`install` warns and leaves numba's behaviour as it is.
"""

from __future__ import annotations

import functools
import hashlib
import importlib.abc
import importlib.util
import os
import re
import sys
import warnings
from pathlib import Path

_ROOTS: list[Path] = []


def _inside(path: Path) -> Path | None:
    for root in _ROOTS:
        if path == root or root in path.parents:
            return root
    return None


def _module_file(root: Path, parts: list[str]) -> Path | None:
    """The file of module ``root.parent / parts`` (a module or a package), if it is under
    ``root``."""
    p = root.parent.joinpath(*parts)
    for cand in (p.with_suffix(".py"), p / "__init__.py"):
        if cand.is_file() and _inside(cand.resolve()) == root:
            return cand.resolve()
    return None


_FROM = re.compile(r"^[ \t]*from[ \t]+(\.*)([\w.]*)[ \t]+import[ \t]+(\([^)]*\)|[^\n#;]*)",
                   re.MULTILINE)
_IMPORT = re.compile(r"^[ \t]*import[ \t]+([\w., \t]+)", re.MULTILINE)


@functools.cache
def _imports(path: Path, mtime_ns: int, size: int) -> tuple[Path, ...]:
    """The files under the same root that the module at ``path`` imports (any import
    statement in it, at any depth: a function-level import may be inlined too). Read with
    regular expressions, not ``ast`` (10-100x faster; this runs at every start): a match inside
    a string literal only adds a file to the key, which can cost a recompilation, never a
    stale cache."""
    root = _inside(path)
    assert root is not None
    rel = path.relative_to(root.parent).with_suffix("").parts
    package = list(rel[:-1])  # the package a relative import starts from
    text = path.read_text(encoding="utf-8", errors="replace")
    found: set[Path] = set()

    def add(parts: list[str]) -> None:
        f = _module_file(root, parts)
        if f is not None:
            found.add(f)

    # Only the modules named: a package on the way runs too, but its names reach the importer
    # only through an import of the package itself (then it is named).
    for m in _IMPORT.finditer(text):
        for name in m.group(1).split(","):
            words = name.split()
            if words:
                add(words[0].split("."))
    for m in _FROM.finditer(text):
        level, module = len(m.group(1)), m.group(2)
        base = package[:len(package) - (level - 1)] if level else []
        mod = base + (module.split(".") if module else [])
        if module:
            add(mod)
        for name in m.group(3).strip("()").split(","):  # ``from . import x``: x may be a module
            words = name.split()
            if words and words[0].isidentifier():
                add([*mod, words[0]])
    found.discard(path)
    return tuple(sorted(found))


def _file_digest(path: Path) -> bytes:
    return hashlib.sha256(path.read_bytes()).digest()


@functools.cache
def closure_stamp(py_file: str) -> str:
    """A digest of the content of ``py_file`` and of every module under its root that it
    imports, transitively (the key numba's cache is checked against)."""
    start = Path(py_file).resolve()
    seen: set[Path] = set()
    todo = [start]
    while todo:
        p = todo.pop()
        if p in seen:
            continue
        seen.add(p)
        st = p.stat()
        todo.extend(_imports(p, st.st_mtime_ns, st.st_size))
    h = hashlib.sha256()
    for p in sorted(seen):
        h.update(str(p).encode())
        h.update(_file_digest(p))
    return h.hexdigest()


def install(root: str | os.PathLike) -> None:
    """Key numba's cache of every function defined in a file under ``root`` (a package
    directory) on the sources it imports (see the module's docstring).

    If numba is not imported yet, the locators are put in place the moment it is (its
    ``numba.core.caching`` module, which numba imports with itself, before any function can be
    compiled or decorated): importing numba takes ~0.7 s, which a command that compiles nothing
    (``spheresim --help``, a refused flag) need not pay. Where numba's locators are not as
    expected, a warning says so and numba's behaviour stays."""
    r = Path(root).resolve()
    if r not in _ROOTS:
        _ROOTS.append(r)
    caching = sys.modules.get("numba.core.caching")
    if caching is not None:
        _put_locators(caching)
    elif not any(isinstance(f, _AfterCachingImport) for f in sys.meta_path):
        sys.meta_path.insert(0, _AfterCachingImport())


class _AfterCachingImport(importlib.abc.MetaPathFinder):
    """An import hook that runs :func:`_put_locators` right after ``numba.core.caching`` is
    executed, then removes itself (Python has no public post-import hook)."""

    def find_spec(self, fullname, path, target=None):
        """The normal spec of ``numba.core.caching``, its loader wrapped; None for others."""
        if fullname != "numba.core.caching":
            return None
        sys.meta_path.remove(self)
        spec = importlib.util.find_spec(fullname)  # by the other finders, whichever has it
        if spec is None or spec.loader is None or not hasattr(spec.loader, "exec_module"):
            warnings.warn(f"spheresim: numba.core.caching is loaded in a way spheresim does "
                          f"not know ({spec!r}); numba's cache keeps only the function's own "
                          "file as its key: delete __pycache__/*.nbi after editing a compiled "
                          "law", RuntimeWarning, stacklevel=2)
            return spec
        loader_exec = spec.loader.exec_module

        def exec_module(module):
            loader_exec(module)
            _put_locators(module)

        spec.loader.exec_module = exec_module
        return spec


def _put_locators(caching) -> bool:
    """Put the closure-keyed locators in front of numba's own (once)."""
    try:
        bases = (caching.UserProvidedCacheLocator, caching.InTreeCacheLocator,
                 caching.UserWideCacheLocator)
        impl = caching.CacheImpl
        classes = impl._locator_classes  # noqa: SLF001 - numba has no public hook for it
    except AttributeError as exc:  # pragma: no cover - a numba we do not know
        warnings.warn(f"spheresim: numba's cache keeps only the function's own file as its "
                      f"key ({exc}); delete __pycache__/*.nbi after editing a compiled law",
                      RuntimeWarning, stacklevel=2)
        return False
    if any(getattr(c, "_spheresim", False) for c in classes):
        return True

    class _Stamped:
        _spheresim = True

        def get_source_stamp(self):
            return ("spheresim-closure", closure_stamp(self._py_file))

        @classmethod
        def from_function(cls, py_func, py_file):
            if _inside(Path(py_file).resolve()) is None:
                return None
            return super().from_function(py_func, py_file)

    ours = [type(f"Closure{b.__name__}", (_Stamped, b), {"__module__": __name__})
            for b in bases]
    classes[0:0] = ours
    return True
