"""Errors a user can act on.

Every problem with user input (a session file, a video, a label table) is a
:class:`HairlabError` whose message names the file and the problem on one line.
The CLI prints it and exits with status 2. :class:`HairlabErrors` carries every
problem found in one file (``hairlab check`` lists them all).
"""

from __future__ import annotations

import os

__all__ = ["HairlabError", "HairlabErrors"]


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

    def __reduce__(self):  # pickled as it was made (a worker process's error reaches the caller whole)
        return type(self), (self.path, self.problem)

    @property
    def lines(self) -> list[str]:
        """Every problem, one line each (here just this one)."""
        return [str(self)]


class HairlabErrors(HairlabError):
    """Several problems with one file; reads as the first, :attr:`lines` lists them all.

    Parameters
    ----------
    path : str or os.PathLike or None
        The file at fault.
    problems : list of str
        What is wrong, one line each (at least one).
    """

    def __init__(self, path: str | os.PathLike | None, problems: list[str]):
        if not problems:
            raise ValueError("problems: expected at least one")
        super().__init__(path, problems[0])
        self.problems = [" ".join(str(p).split()) for p in problems]

    def __reduce__(self):
        return type(self), (self.path, self.problems)

    @property
    def lines(self) -> list[str]:
        """Every problem, each one line naming the file."""
        return [p if self.path is None else f"{self.path}: {p}" for p in self.problems]
