"""The one exception type of the wire contract."""


class ProtocolError(ValueError):
    """A message, key or layout does not follow the contract.

    `field` names the offending field (or key chunk / layout) so a service can log and count
    rejections per kind without parsing the message text.
    """

    def __init__(self, field: str, reason: str) -> None:
        super().__init__(f"{field}: {reason}")
        self.field = field
        self.reason = reason
