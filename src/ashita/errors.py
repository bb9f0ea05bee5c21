"""Errors that the command line reports as one line and a non-zero exit."""


class AshitaError(Exception):
    """Base of every error ashita reports to a user (bad input, backend failure)."""


class FormatError(AshitaError):
    """A file is missing, malformed, of the wrong format version or inconsistent."""


class BackendError(AshitaError):
    """A model backend (encoder, LLM) failed or is not installed."""


class ConfigError(AshitaError):
    """A setting (command-line option, config-file value, config dataclass field) is out of range."""
