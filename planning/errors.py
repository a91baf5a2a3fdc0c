"""Errors a user can fix (bad scenario, bad config): the CLI prints them as one line, no traceback."""


class InputError(ValueError):
    """Invalid user input. The message names the field, the value and the rule."""
