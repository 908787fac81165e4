"""The one exception type that stereo_ro raises for input it cannot use."""


class InputError(ValueError):
    """Input that no estimate can be made from: wrong shapes, NaNs, too few or degenerate rays.

    The message says what is wrong in one line, naming the offending argument
    (or file, at the front end).
    """
