"""Errors a user can cause and fix.

Everything that is the user's fault (a bad file, a bad option, impossible
parameters) raises :class:`MyogenError`. The CLI turns it into one line on
stderr and exit status 2; anything else is an internal failure (status 1).

:class:`DataError` and :class:`ParameterError` are also ``ValueError``\\ s, as
the scikit-learn protocol expects of an estimator given bad data or bad
parameters (``except ValueError`` in a grid search catches them).
"""


class MyogenError(Exception):
    """A problem with the user's input, with a message that names it."""


class DataError(MyogenError, ValueError):
    """A recording or array that cannot be read or used (names the file and line, or the argument)."""


class ParameterError(MyogenError, ValueError):
    """An option or parameter with an impossible value (names the option or parameter)."""
