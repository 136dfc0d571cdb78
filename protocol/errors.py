"""Exceptions of the protocol package. Each carries a machine-readable ``code``."""


class ProtocolError(ValueError):
    """A message that cannot be accepted. ``code`` is what goes into the ``error`` reply."""

    code = "bad_message"

    def __init__(self, message: str, code: str | None = None):
        super().__init__(message)
        if code is not None:
            self.code = code


class StlError(ProtocolError):
    """A binary STL that is malformed, over a limit, or has non-finite coordinates."""

    code = "bad_stl"


class VersionError(ProtocolError):
    """A peer speaking a different major protocol version."""

    code = "version_mismatch"


class LimitError(ProtocolError):
    """A message over a size or count limit."""

    code = "over_limit"
