"""Error types and the exit statuses they map to: 0 done, 2 bad input, 3 a run that became
unstable, 4 a run (or ``validate``) that missed the tolerance its scene's ``[reference]``
declares, 5 an output that could not be written (a full disk, a lost file system, no permission). One status per kind of failure, so a script or a batch system can tell them apart."""

MISSED_REFERENCE = 4


class CisphError(Exception):
    """Base class: a failure with a one-line message and an exit status."""

    exit_code = 1


class InputError(CisphError):
    """Bad input: an unknown key, a wrong type, a missing file. Exit status 2.

    The message is kept to one line whatever the input held (a TOML key may contain a line
    break): line breaks are shown escaped.
    """

    exit_code = 2

    def __init__(self, message: str):
        super().__init__(str(message).replace("\r", "\\r").replace("\n", "\\n"))


class UnstableRun(CisphError):
    """The run became unstable (non-finite value, KSP failure, dt floor). Exit status 3."""

    exit_code = 3


class OutputFailure(CisphError):
    """Writing an output failed on some rank (disk full, I/O error, permission). Exit status 5.

    Raised on every rank together (:mod:`cisph_par.io.guard` agrees on it), so the job ends
    at once instead of leaving the other ranks in a collective write. The previous checkpoint
    is left intact."""

    exit_code = 5

    def __init__(self, message: str):
        super().__init__(str(message).replace("\r", "\\r").replace("\n", "\\n"))
