"""Errors that reach the user as one line and a non-zero exit code."""


class GaugeflowError(Exception):
    """Base class; ``exit_code`` is what the command line returns."""

    exit_code = 1


class InputError(GaugeflowError):
    """A scene, override or command-line argument that cannot be run (exit code 2)."""

    exit_code = 2


class RunStopped(GaugeflowError):
    """The evolution stopped before t_end; what was computed so far has been written.

    ``kind`` is a short tag for tables: "tangled", "nan", "diverged", "dt-underflow", ...
    """

    exit_code = 3

    def __init__(self, kind: str, message: str, t: float | None = None):
        super().__init__(message)
        self.kind = kind
        self.t = t
