"""Why a frame was not applied, and the counters that say how often."""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from enum import StrEnum

__all__ = ["Reason", "REASON_TEXT", "Anomaly", "Health"]


class Reason(StrEnum):
    """Rejection reasons; the string values appear in stats files and logs."""

    BAD_CRC = "bad_crc"  # checksum/CRC byte does not match (any E2E scheme)
    BAD_COUNTER = "bad_counter"  # rolling counter repeated, or went backwards (late frame)
    BAD_DLC = "bad_dlc"  # payload length differs from the DBC's
    UNKNOWN_ID = "unknown_id"  # not in the DBC
    DECODE_ERROR = "decode_error"  # cantools could not decode the payload
    STALE = "stale"  # older than the last accepted frame of its message
    ERROR_FRAME = "error_frame"  # CAN error frame
    REMOTE_FRAME = "remote_frame"  # remote transmission request, carries no data
    FD_FRAME = "fd_frame"  # CAN FD frame on a classic-CAN DBC message
    OTHER_CHANNEL = "other_channel"  # on a channel the profile does not listen to
    INVALID_VALUE = "invalid_value"  # a field's signal holds its "invalid" marker value
    BAD_TIME = "bad_time"  # timestamp not finite, ahead of a live reader's clock, or (logs)
    # far from the frames around it


REASON_TEXT: dict[str, str] = {
    "bad_crc": "checksum/CRC byte does not match",
    "bad_counter": "rolling counter repeated or went backwards",
    "bad_dlc": "payload length differs from the DBC's",
    "unknown_id": "frame ID not in the DBC",
    "decode_error": "the DBC could not decode the payload",
    "stale": "older than the last accepted frame of its message",
    "error_frame": "CAN error frame",
    "remote_frame": "remote request, no data",
    "fd_frame": "CAN FD frame for a classic-CAN message",
    "other_channel": "on a channel that is not the vehicle bus",
    "invalid_value": "signal holds its 'invalid' marker",
    "bad_time": "timestamp not finite, ahead of the clock (live) or far from its neighbours",
    "malformed_line": "log line that could not be parsed",
}


@dataclass(frozen=True, slots=True)
class Anomaly:
    """Something odd that was survived: a counter gap or a reordered pair."""

    t: float
    message: str
    kind: str  # "gap" (frames lost), "reordered" (a late frame filled a gap), "clock_step"
    detail: str


@dataclass
class Health:
    """Counts of what a validator accepted and rejected; cheap to update on every frame."""

    accepted: int = 0
    rejected: Counter = field(default_factory=Counter)
    anomaly_counts: Counter = field(default_factory=Counter)
    anomalies: list[Anomaly] = field(default_factory=list)
    max_kept_anomalies: int = 1000
    first_detail: dict[str, str] = field(default_factory=dict)  # reason -> its first detail

    def reject(self, reason: Reason, detail: str = "") -> None:
        self.rejected[reason.value] += 1
        if detail and reason.value not in self.first_detail:
            self.first_detail[reason.value] = detail

    def note(self, anomaly: Anomaly) -> None:
        self.anomaly_counts[anomaly.kind] += 1
        if len(self.anomalies) < self.max_kept_anomalies:
            self.anomalies.append(anomaly)

    def retract(self, kind: str) -> None:
        """Undo the last anomaly of ``kind`` (a gap later explained as a reordering)."""
        self.anomaly_counts[kind] -= 1
        for i in range(len(self.anomalies) - 1, -1, -1):
            if self.anomalies[i].kind == kind:
                del self.anomalies[i]
                break

    def as_dict(self) -> dict:
        return {
            "accepted": self.accepted,
            "rejected": dict(sorted(self.rejected.items())),
            "anomalies": {k: v for k, v in sorted(self.anomaly_counts.items()) if v},
        }
