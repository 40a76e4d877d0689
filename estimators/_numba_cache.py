"""Numba's on-disk cache of compiled kernels, made safe to depend on.

The kernels of ``estimators`` and ``tenseg_gym`` are ``@njit(cache=True)``. Numba alone
makes two failures of that cache fatal:

* no writable cache location (the package's ``__pycache__``, ``NUMBA_CACHE_DIR``, the user
  cache directory ``~/.cache/numba``): decorating raises ``RuntimeError: cannot cache
  function ...: no locator available``, so ``import tenseg_gym`` fails;
* a damaged cache entry (a truncated ``.nbc`` data or ``.nbi`` index file, say after a
  full disk or a killed process): loading it raises ``EOFError`` (or another unpickling
  error) instead of compiling afresh.

:func:`install` (run once per process when ``estimators`` is imported; ``tenseg_gym``
imports this module before its own kernels) turns both into what a cache should be, a
speed-up only:

* no writable location: the function is compiled in memory in every process, uncached,
  with ONE :class:`NumbaCacheWarning` per process that says how to fix it (set
  ``NUMBA_CACHE_DIR`` to a writable directory);
* a damaged entry is a cache miss: the function is recompiled and the entry rewritten,
  with one :class:`NumbaCacheWarning` per damaged file.

It wraps three numba methods (``Dispatcher.enable_caching``, ``Cache.load_overload`` and
``IndexDataCacheFile._load_index``), process-wide, so other numba users in the process
get the same fallback; a method numba no longer has is left alone. Everything else
(where the cache lives, what invalidates it) stays numba's.

A kernel that calls njit functions of other source files compiles them in, but numba
keys its cache entries on the kernel's own file only: after an edit to the other file
alone it would load the stale machine code. :func:`declare_source_dependencies` names
those files (before the file's kernels are decorated); its entries then also carry the
content hashes of the files it depends on (transitively), so any edit there is a cache
miss.

Compilation is announced: the first time in a process that numba actually compiles a
kernel of a watched package (a cache miss: a cold or invalidated cache; cache hits are
silent), one line goes to stderr (:func:`announce_compilation` sets its text and the
packages; ``estimators`` by default), and on a terminal a status line names the kernel
being compiled and the time so far, erased when that compilation ends. Numba's own
event ``numba:compile`` drives it (it fires on cache misses only).
"""

from __future__ import annotations

import functools
import os
import sys
import time
import warnings
from typing import Any

from numba.core import caching, dispatcher
from numba.core import event as numba_event

__all__ = [
    "CompileAnnouncer",
    "NumbaCacheWarning",
    "announce_compilation",
    "declare_source_dependencies",
    "dependency_stamp",
    "install",
]

# The parallel kernels (numba prange, OpenMP threading layer) meet at a barrier after
# every loop; GNU OpenMP's default there is to spin. On a machine shared with other work
# (more runnable threads than cores) the spinning threads burn the time slices the
# working ones need: a 3 ms batch step took 18-20 ms here at load 12 on 2 cores. Sleeping
# waiters cost ~nothing when the machine is quiet. Set before numba starts its threads
# (at the first parallel call); a value the user set wins.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

_MARK = "_tenseg_cache_guard"


class NumbaCacheWarning(RuntimeWarning):
    """Numba's cache could not be used; kernels are compiled instead (slower start)."""


_warned_uncached = False
_warned_files: set[str] = set()


def _warn_uncached(py_func: Any) -> None:
    global _warned_uncached
    if _warned_uncached:
        return
    _warned_uncached = True
    warnings.warn(
        f"numba cannot cache compiled kernels ({py_func.__module__}.{py_func.__qualname__} "
        "and the rest): no writable cache location (the package's __pycache__, "
        "NUMBA_CACHE_DIR, the user cache directory). They are compiled in every process "
        "instead; set NUMBA_CACHE_DIR to a writable directory to cache them.",
        NumbaCacheWarning,
        stacklevel=4,
    )


def _warn_damaged(entry: str, exc: BaseException) -> None:
    if entry in _warned_files:
        return
    _warned_files.add(entry)
    warnings.warn(
        f"numba cache entry {entry} is damaged ({type(exc).__name__}: {exc}); "
        "ignored: the function is recompiled and the entry rewritten",
        NumbaCacheWarning,
        stacklevel=4,
    )


def _wrap(owner: type, name: str, make: Any) -> None:
    original = getattr(owner, name, None)
    if original is None or getattr(original, _MARK, False):
        return
    wrapped = functools.wraps(original)(make(original))
    setattr(wrapped, _MARK, True)
    setattr(owner, name, wrapped)


def _enable_caching(original: Any) -> Any:
    def enable_caching(self: Any) -> None:
        try:
            original(self)
        except RuntimeError as exc:
            if "no locator available" not in str(exc):
                raise
            _warn_uncached(self.py_func)  # self._cache stays numba's NullCache

    return enable_caching


def _load_overload(original: Any) -> Any:
    def load_overload(self: Any, sig: Any, target_context: Any) -> Any:
        try:
            return original(self, sig, target_context)
        except Exception as exc:  # noqa: BLE001 - any damage to an entry is a cache miss
            func = getattr(self, "_py_func", None)
            name = getattr(func, "__qualname__", repr(self))
            module = getattr(func, "__module__", "?")
            _warn_damaged(f"of {module}.{name} in {getattr(self, '_cache_path', '?')}", exc)
            return None

    return load_overload


def _load_index(original: Any) -> Any:
    def _load_index(self: Any) -> dict:
        try:
            return original(self)
        except Exception as exc:  # noqa: BLE001 - a damaged index is an empty one
            _warn_damaged(f"index {getattr(self, '_index_path', '?')}", exc)
            return {}

    return _load_index


class CompileAnnouncer(numba_event.Listener):
    """Listener of numba's ``numba:compile`` events (see the module docstring)."""

    def __init__(self) -> None:
        self.packages: set[str] = {"estimators"}
        self.message = "compiling numba kernels, first run only (cached on disk afterwards)"
        self.announced = False
        self.compiled = 0
        self._depth = 0
        self._start = 0.0

    def _watched(self, event: Any) -> str | None:
        data = event.data if isinstance(event.data, dict) else {}
        func = getattr(data.get("dispatcher"), "py_func", None)
        module = getattr(func, "__module__", "") or ""
        if module.split(".")[0] not in self.packages:
            return None
        return f"{module}.{getattr(func, '__qualname__', '?')}"

    def on_start(self, event: Any) -> None:
        name = self._watched(event)
        if name is None:
            return
        stream = sys.stderr
        if not self.announced:
            self.announced = True
            self._start = time.perf_counter()
            text = self.message
            if _warned_uncached:
                text = text.replace("first run only", "in every run: no writable cache")
            print(text, file=stream, flush=True)
        self._depth += 1
        self.compiled += 1
        if _is_terminal(stream):
            elapsed = time.perf_counter() - self._start
            stream.write(f"\r  compiling {name} ({self.compiled} kernels, {elapsed:.0f} s)\033[K")
            stream.flush()

    def on_end(self, event: Any) -> None:
        if self._watched(event) is None:
            return
        self._depth = max(0, self._depth - 1)
        if self._depth == 0 and _is_terminal(sys.stderr):
            sys.stderr.write("\r\033[K")
            sys.stderr.flush()


def _is_terminal(stream: Any) -> bool:
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):
        return False


#: the process's one announcer (registered by :func:`install`)
ANNOUNCER = CompileAnnouncer()


def announce_compilation(message: str, packages: tuple[str, ...]) -> None:
    """Set the first-compilation line and add ``packages`` (top-level names) to the
    packages whose kernels are announced."""
    ANNOUNCER.message = message
    ANNOUNCER.packages.update(packages)


#: absolute path of a source file -> the source files whose njit functions its kernels
#: call (compile in)
_DEPENDENCIES: dict[str, tuple[str, ...]] = {}


def declare_source_dependencies(source_file: str, *dependencies: str) -> None:
    """The kernels of ``source_file`` call njit functions of ``dependencies`` (paths of
    Python source files): their cache entries are stale when any of those (or what they
    depend on) changes. Call it at the top of ``source_file`` (``__file__``), before its
    ``@njit(cache=True)`` functions are defined."""
    _DEPENDENCIES[os.path.abspath(source_file)] = tuple(os.path.abspath(d) for d in dependencies)


def _content_hash(path: str) -> object:
    st = os.stat(path)
    hash_file = getattr(caching, "_hash_source_file", None)  # numba's own (>= 0.60)
    if hash_file is None:
        return (st.st_mtime, st.st_size)
    return hash_file(path, st.st_mtime, st.st_size)


def dependency_stamp(source_file: str) -> tuple:
    """((file name, content hash), ...) of what ``source_file`` depends on, transitively
    (empty when it declared nothing)."""
    seen, order, todo = {os.path.abspath(source_file)}, [], [os.path.abspath(source_file)]
    while todo:
        for dependency in _DEPENDENCIES.get(todo.pop(), ()):
            if dependency not in seen:
                seen.add(dependency)
                order.append(dependency)
                todo.append(dependency)
    return tuple((os.path.basename(d), _content_hash(d)) for d in order)


def _get_source_stamp(original: Any) -> Any:
    def get_source_stamp(self: Any) -> Any:
        stamp = original(self)
        path = getattr(self, "_py_file", None)
        if path is None or os.path.abspath(path) not in _DEPENDENCIES:
            return stamp
        return (stamp, dependency_stamp(path))

    return get_source_stamp


def install() -> None:
    """Install the fallbacks described in the module docstring (idempotent)."""
    _wrap(dispatcher.Dispatcher, "enable_caching", _enable_caching)
    for locator in vars(caching).values():  # every locator that stamps its source file
        if isinstance(locator, type) and "get_source_stamp" in vars(locator):
            _wrap(locator, "get_source_stamp", _get_source_stamp)
    _wrap(caching.Cache, "load_overload", _load_overload)
    index_file = getattr(caching, "IndexDataCacheFile", None) or getattr(
        caching, "_IndexDataCacheFile", None
    )
    if index_file is not None:
        _wrap(index_file, "_load_index", _load_index)
    if not getattr(numba_event, _MARK, False):
        numba_event.register("numba:compile", ANNOUNCER)
        setattr(numba_event, _MARK, True)


install()
