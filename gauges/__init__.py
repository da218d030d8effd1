"""Gauges of surface independence and the matching time derivatives, by tensor family."""
from .registry import Registry, UnknownName  # noqa: F401
from . import vector  # noqa: F401
