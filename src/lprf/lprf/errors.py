"""The base of every error that reports bad input to a user (a CLI prints it, a service returns it)."""


class LprfError(Exception):
    """Bad input or data that cannot give a trustworthy result; the message says what and how to fix it."""
