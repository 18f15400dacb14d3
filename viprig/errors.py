"""The one exception type users see."""


class RigError(ValueError):
    """Raised for input a person can fix: a bad file, an invalid skeleton, a malformed prompt.

    The message always says what was wrong and what to do about it.
    """
