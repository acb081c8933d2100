"""The one exception family of phalanx; the CLI turns it into a clean message and exit code 2."""


class PhalanxError(Exception):
    """Base of every error phalanx raises on purpose (bad input, impossible request)."""


class ConfigError(PhalanxError):
    """A scenario, study or estimator configuration is invalid.

    The message names the file (when there is one), the field and what was expected.
    """


class DataError(PhalanxError):
    """A data file (real recording, pyfg file, stored results) cannot be read as asked."""
