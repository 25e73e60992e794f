"""User-facing errors of the surrogate: the CLI prints them as one line and exits non-zero."""


class SurrogateError(Exception):
    """Bad input (dataset, checkpoint, split, option); the message is one line for the user."""
