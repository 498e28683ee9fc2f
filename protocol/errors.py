"""The one exception type of the wire contract."""

MAX_REASON_CHARS = 300


class ProtocolError(ValueError):
    """A message, key or layout does not follow the contract.

    `field` names the offending field (or key chunk / layout) so a service can log and count
    rejections per kind without parsing the message text. Both are truncated: reasons often
    quote the offending input, and a hostile payload must not turn into a megabyte log line.
    """

    def __init__(self, field: str, reason: str) -> None:
        field, reason = _clip(str(field), 80), _clip(str(reason), MAX_REASON_CHARS)
        super().__init__(f"{field}: {reason}")
        self.field = field
        self.reason = reason


def _clip(text: str, limit: int) -> str:
    return text if len(text) <= limit else text[: limit - 1] + "…"
