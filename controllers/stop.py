"""The request to end a run safely, with a reason (raised by any part of the node)."""

from __future__ import annotations

from skidbench.dbc.errors import SkidbenchError


class StopRun(SkidbenchError):  # noqa: N818 - a request to stop, not an error type
    """Raised inside the loop to end the run safely with a reason."""

    def __init__(self, reason: str, exit_code: int = 1) -> None:
        super().__init__(reason)
        self.reason = reason
        self.exit_code = exit_code
