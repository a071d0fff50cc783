"""The one error type the command line turns into a one-line message and exit status 2."""


class UserError(ValueError):
    """Bad input from the user: a file, a parameter, an image."""
