"""Errors a user can act on. The CLI prints them as one clear message (no traceback) and exits with status 2."""


class DfxError(Exception):
    """Base class: the message names what was wrong and what was expected."""


class CheckpointError(DfxError):
    """A policy checkpoint is missing, unreachable, corrupted or of an unsupported type."""


class FeatureMismatchError(DfxError):
    """A checkpoint's observation/action features do not fit the env or dataset."""


class DatasetError(DfxError):
    """A dataset is missing, empty or malformed."""


class ConfigError(DfxError):
    """A configuration value is out of range or inconsistent."""
