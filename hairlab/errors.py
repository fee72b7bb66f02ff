"""Errors a user can act on.

Every problem with user input (a session file, a video, a label table) is a
:class:`HairlabError` whose message names the file and the problem on one line.
The CLI prints it and exits with status 2.
"""

from __future__ import annotations

import os

__all__ = ["HairlabError"]


class HairlabError(ValueError):
    """A problem with user input, reported as ``"<file>: <problem>"``.

    Parameters
    ----------
    path : str or os.PathLike or None
        The file (or folder) at fault.
    problem : str
        What is wrong, in one line.
    """

    def __init__(self, path: str | os.PathLike | None, problem: str):
        self.path = None if path is None else os.fspath(path)
        self.problem = " ".join(str(problem).split())  # one line, always
        super().__init__(self.problem if self.path is None else f"{self.path}: {self.problem}")
