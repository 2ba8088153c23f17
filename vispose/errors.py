"""The one error type every loader and command raises for bad user input.

A :class:`VisposeError` carries the file, the line or key, and a hint for the fix.
The command-line front end prints it as one line and exits with status 2.
"""

from __future__ import annotations

from os import PathLike


class VisposeError(Exception):
    """Bad input or an impossible request, described for the user.

    Parameters
    ----------
    message:
        What is wrong, without the file name (that is added from ``path``).
    path:
        The file or folder concerned, if any.
    line:
        1-based line number inside ``path``, if known.
    key:
        The key or field inside ``path`` (e.g. ``cam0.intrinsics``), if known.
    hint:
        How to fix it, in a few words.
    """

    def __init__(
        self,
        message: str,
        *,
        path: str | PathLike[str] | None = None,
        line: int | None = None,
        key: str | None = None,
        hint: str | None = None,
    ) -> None:
        self.message = message
        self.path = None if path is None else str(path)
        self.line = line
        self.key = key
        self.hint = hint
        super().__init__(str(self))

    def __str__(self) -> str:
        where = ""
        if self.path is not None:
            where = self.path
            if self.line is not None:
                where += f":{self.line}"
            where += ": "
        key = f"{self.key}: " if self.key else ""
        hint = f" ({self.hint})" if self.hint else ""
        text = f"{where}{key}{self.message}{hint}"
        return " ".join(text.split())  # always one line


__all__ = ["VisposeError"]
