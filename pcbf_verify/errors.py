"""Errors a user can act on.  The command line turns them into one line and exit code 2."""


class InputError(Exception):
    """Bad input from the user: arguments, a model file, a system reference."""
