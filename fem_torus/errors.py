"""Exceptions shared by the solvers, the scene reader and the command line.

The command line maps them to exit codes (see ``interfaces``):

* :class:`InputError` (and its subclass :class:`SceneError`) -> exit 2, a one-line message;
* a path that stopped before its end -> exit 3 (the result object says why).
"""

from __future__ import annotations


class InputError(ValueError):
    """Bad input from the user: a scene, an option or a file. Exit status 2."""


class SceneError(InputError):
    """A scene key is missing, unknown, of the wrong type or out of range.

    Parameters
    ----------
    key : str
        Dotted name of the offending key, e.g. ``"rim.k"``.
    message : str
        What is wrong and what is allowed.
    """

    def __init__(self, key: str, message: str):
        self.key = key
        super().__init__(f"{key}: {message}" if key else message)


class MeshError(InputError):
    """A meridian mesh that cannot be used (missing, unreadable, not spanning [0, pi], ...)."""
