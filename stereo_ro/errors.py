"""The exceptions stereo_ro raises for input it cannot use and runs cut short, and the exit statuses."""

import enum


class InputError(ValueError):
    """Input that no estimate can be made from: wrong shapes, NaNs, too few or degenerate rays.

    The message says what is wrong in one line, naming the offending argument
    (or file, at the front end).
    """


class RunCutShort(RuntimeError):
    """A run cut short by its environment: a worker lost, memory or disk exhausted.

    The pairs finished before it are kept; ``--resume`` completes the run. The command line
    exits with :attr:`ExitCode.CUT_SHORT`.
    """


class ExitCode(enum.IntEnum):
    """The command line's exit statuses: the one place that defines them (README lists them)."""

    OK = 0
    BUG = 1  # a bug of stereo_ro
    BAD_INPUT = 2  # malformed or unreadable input: files, options, values
    ESTIMATE_FAILED = 3  # valid input, but the estimate failed or is degenerate
    CUT_SHORT = 4  # cut short by the environment; --resume completes the run
    SIGINT = 130
    SIGTERM = 143


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised in the main thread by the command line's handler.

    A subclass of KeyboardInterrupt so that every clean-up written for Ctrl-C (the pool's
    shutdown, the temporary folders) runs for it too; the command line exits with
    :attr:`ExitCode.SIGTERM` instead of :attr:`ExitCode.SIGINT`.
    """
