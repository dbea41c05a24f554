"""Error types. Imports nothing from the package.

``InputError`` is a user mistake (bad file, bad flag): the CLI prints its message as one line and exits 2.
Anything else is a bug and keeps its traceback.
"""


class InputError(Exception):
    """A user's input is wrong; the message names the file and the problem in one line."""


class ShapeError(ValueError):
    """An array has the wrong shape; the message states expected and actual shapes."""


class ArtefactError(InputError):
    """A stage artefact (``.npz``) is missing, from an incompatible version, or lacks a key."""
