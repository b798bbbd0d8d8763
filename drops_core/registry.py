"""Provider registries: one small name → callable table per stage kind (depth providers, tracker, ...).

A stage dispatches ``params.provider`` through its registry instead of an ``if/elif`` on strings, so an unknown name
fails with the list of known ones and ``drops status`` can list every stage's providers. A module registers a
provider with the decorator::

    DEPTH = Registry("depth")

    @DEPTH.register("sgbm")
    def sgbm_depth(...): ...
"""

from __future__ import annotations

from collections.abc import Callable

from drops_core.errors import DropsError


class Registry:
    """Named callables of one kind, in registration order."""

    def __init__(self, kind: str):
        self.kind = kind
        self._entries: dict[str, Callable] = {}

    def register(self, name: str) -> Callable[[Callable], Callable]:
        def add(fn: Callable) -> Callable:
            if name in self._entries:
                raise DropsError(f"{self.kind} provider '{name}' registered twice")
            self._entries[name] = fn
            return fn

        return add

    def get(self, name: str) -> Callable:
        if name not in self._entries:
            raise DropsError(f"unknown {self.kind} provider '{name}' (known: {', '.join(self._entries)})")
        return self._entries[name]

    def names(self) -> list[str]:
        return list(self._entries)

    def __contains__(self, name: str) -> bool:
        return name in self._entries
