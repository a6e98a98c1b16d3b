"""Errors a user can act on. The CLI prints them as one line (no traceback)."""


class ShapespaceError(Exception):
    """Base class: the message is a complete, single-line explanation for the user."""


class InputError(ShapespaceError):
    """A file or argument given by the user is unreadable, malformed or unusable.

    The message names the file (or argument) and the problem, e.g.
    ``chair.obj: mesh has no faces``.
    """

    def __init__(self, source: object, problem: str):
        self.source = str(source)
        self.problem = problem
        super().__init__(f"{self.source}: {problem}")
