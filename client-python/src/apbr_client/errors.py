"""The package's exceptions: one for the server's ``error`` messages, one for a lost connection."""
from __future__ import annotations

from typing import Optional, Union

RequestId = Union[int, str, None]

#: The closed list of protocol/README.md section 10: a client may switch on these.
ERROR_CODES = frozenset({
    "bad_json", "too_large", "unknown_type", "unknown_field", "missing_field", "bad_value",
    "out_of_range", "version_mismatch", "hello_required", "duplicate_hello", "not_open",
    "unknown_dataset", "budget_exceeded", "rate_limited", "server_full", "idle_timeout",
    "shutting_down", "data_error", "internal", "unauthorized", "origin_not_allowed",
})

#: Codes after which retrying fails the same way until the configuration or the token changes
#: (protocol/README.md section 10), so a reconnect does not try them again.
FINAL_CODES = frozenset({"unauthorized", "origin_not_allowed", "server_full", "version_mismatch"})


class ServerError(Exception):
    """An ``error`` message from the server (protocol/README.md 6.6).

    ``code`` is one of :data:`ERROR_CODES`; ``message`` names the field path first
    (``camera.eye[1]: not a number``); ``request_id`` is the id of the message it answers (or
    None); ``fatal`` says the server closed the connection after it.
    """

    def __init__(self, code: str, message: str, request_id: RequestId = None, fatal: bool = False) -> None:
        super().__init__(f"{code}: {message}")
        self.code = code
        self.message = message
        self.request_id = request_id
        self.fatal = fatal

    @classmethod
    def from_message(cls, message: dict) -> "ServerError":
        return cls(str(message.get("code", "internal")), str(message.get("message", "")),
                   message.get("request_id"), bool(message.get("fatal", False)))


class SessionClosed(ConnectionError):
    """The WebSocket is closed (the server stopped, the network failed, or :meth:`close` ran).

    ``error`` holds the fatal :class:`ServerError` that closed it, when the server said why.
    """

    def __init__(self, reason: str, error: Optional[ServerError] = None) -> None:
        super().__init__(reason)
        self.error = error
