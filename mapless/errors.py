"""Errors that reach the user as one clear line (file, key or message, and what is wrong)."""


class UserError(Exception):
    """A problem with the user's input: `mapless` prints it as one line and exits with status 2."""
