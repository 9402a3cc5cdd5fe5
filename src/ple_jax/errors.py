"""One exception type for bad input, so the CLI can print one clear line and exit non-zero."""


class PleInputError(ValueError):
    """Input that ple_jax refuses before doing any work: the message names the file or field."""


def require(condition: bool, message: str) -> None:
    """Raise PleInputError(message) unless condition holds (host-side validation only)."""
    if not condition:
        raise PleInputError(message)
