"""Named registries (gauges, time derivatives, ...) that tests can loop over."""
from __future__ import annotations


class UnknownName(LookupError):
    """A name that is not in a registry; the message lists what is."""

    def __init__(self, kind: str, name, known):
        self.kind, self.name, self.known = kind, name, list(known)
        super().__init__(f"unknown {kind} {name!r} (known: {', '.join(self.known)})")

    def __str__(self):
        return self.args[0]


class Registry(dict):
    """An ordered name -> object mapping whose lookups fail with a helpful message."""

    def __init__(self, kind: str):
        super().__init__()
        self.kind = kind

    def register(self, obj):
        if obj.name in self:
            raise ValueError(f"{self.kind} {obj.name!r} registered twice")
        self[obj.name] = obj
        return obj

    def __getitem__(self, name):
        try:
            return super().__getitem__(name)
        except KeyError:
            raise UnknownName(self.kind, name, self.keys()) from None
