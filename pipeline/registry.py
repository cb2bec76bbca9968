"""Registries of the extension points: one name per entry, found by name, refusing duplicates.

Every concept a user may add (identification method, observable family, trajectory family,
controller type, estimator) is kept in one :class:`Registry`. Adding one takes one module that
registers its entry when imported and one YAML option naming it, with the module under the key
``module`` so that the pipeline imports it before it looks the name up::

    # my_package/ridge.py
    from pipeline.regression import IDENTIFICATION_METHODS

    @IDENTIFICATION_METHODS.register("ridge")
    def solve(problem, ...): ...

    # conf/identify/ridge.yaml
    defaults: [common, _self_]
    method: ridge
    module: my_package.ridge

The built-in entries of a registry either live in the module that defines it or in modules it
names as ``builtin_modules`` (imported on the first lookup, so that a module of built-ins may
import the registry without an import circle).
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Iterator, Mapping, Sequence
from typing import Generic, TypeVar, overload

from pipeline.errors import ConfigError

T = TypeVar("T")


class Registry(Mapping[str, T], Generic[T]):
    """Name -> entry of one extension point; a read-only mapping plus :meth:`register`.

    Parameters
    ----------
    kind
        What an entry is, as error messages name it (``"identification method"``).
    builtin_modules
        Modules whose import registers the built-in entries; imported on the first lookup.
    """

    def __init__(self, kind: str, builtin_modules: Sequence[str] = ()) -> None:
        self.kind = kind
        self._builtin_modules = tuple(builtin_modules)
        self._builtins_loaded = not self._builtin_modules
        self._entries: dict[str, T] = {}

    @overload
    def register(self, name: str) -> Callable[[T], T]: ...

    @overload
    def register(self, name: str, entry: T) -> T: ...

    def register(self, name: str, entry: T | None = None) -> T | Callable[[T], T]:
        """Register ``entry`` as ``name``; without ``entry``, a decorator that does.

        Raises
        ------
        ValueError
            ``name`` is already registered (a second module, or one imported twice under two names).
        """
        if entry is None:
            return lambda e: self.register(name, e)
        if not isinstance(name, str) or not name:
            raise ValueError(f"{self.kind} names must be non-empty strings, got {name!r}")
        if name in self._entries:
            raise ValueError(f"{self.kind} {name!r} is registered twice")
        self._entries[name] = entry
        return entry

    def load(self, module: str | None, key: str = "module") -> None:
        """Import ``module`` (a dotted name, ``None`` for none) so that its entries register.

        Raises
        ------
        ConfigError
            Key ``key``: the module cannot be imported.
        """
        if module is None:
            return
        try:
            importlib.import_module(str(module))
        except ImportError as exc:
            raise ConfigError(key, f"cannot import {module!r} ({exc})") from None

    def get_entry(self, name: str, key: str, module: str | None = None) -> T:
        """The entry ``name`` (after importing ``module``, if given).

        Raises
        ------
        ConfigError
            Key ``key``: no entry of that name (the message lists the registered ones).
        """
        self.load(module, f"{key.rsplit('.', 1)[0]}.module" if "." in key else "module")
        self._load_builtins()
        if name not in self._entries:
            raise ConfigError(key, f"unknown {self.kind} {name!r}; valid: {', '.join(self.names())}")
        return self._entries[name]

    def names(self) -> tuple[str, ...]:
        """The registered names, sorted."""
        self._load_builtins()
        return tuple(sorted(self._entries))

    def _load_builtins(self) -> None:
        if not self._builtins_loaded:
            self._builtins_loaded = True
            for module in self._builtin_modules:
                importlib.import_module(module)

    def __getitem__(self, name: str) -> T:
        self._load_builtins()
        return self._entries[name]

    def __iter__(self) -> Iterator[str]:
        return iter(self.names())

    def __len__(self) -> int:
        self._load_builtins()
        return len(self._entries)

    def __repr__(self) -> str:
        return f"Registry({self.kind!r}: {', '.join(self.names())})"
