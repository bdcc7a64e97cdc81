"""Error types that map to the documented exit statuses (DESIGN.md, contracts)."""


class CisphError(Exception):
    """Base class: a failure with a one-line message and an exit status."""

    exit_code = 1


class InputError(CisphError):
    """Bad input: an unknown key, a wrong type, a missing file. Exit status 2."""

    exit_code = 2


class UnstableRun(CisphError):
    """The run became unstable (non-finite value, KSP failure, dt floor). Exit status 3."""

    exit_code = 3
