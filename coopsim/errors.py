"""Errors that reach the user as a clear message and exit status 2 (no traceback)."""


class CoopsimError(Exception):
    """Base class of user-facing errors (bad file, bad argument, bad message)."""
