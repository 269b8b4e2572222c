"""The one exception type the command line turns into a one-line message and exit status 2."""


class UserError(ValueError):
    """Bad input from the user: the message names the problem and what to do about it.

    The ``ram`` dispatcher prints ``ram <command>: error: <message>`` on stderr and exits with status 2,
    without a traceback. Library callers get a ``ValueError`` (this subclasses it), so the message must stand
    alone: library code names its parameters, and the command-line modules name the flags that set them.
    """
