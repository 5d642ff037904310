"""End-to-end protection schemes: checksums that ride in a byte of the frame.

Schemes register by name (``j1850``, ``toyota``) so the codec can look them up from
configuration without knowing any vehicle. Each scheme protects the bytes *before* its checksum
byte, which covers both layouts in use: the drive-by-wire kit's CRC in byte 7 over bytes 0..6,
and Toyota's checksum in the last byte over all the others.
"""

from __future__ import annotations

from collections.abc import Callable

__all__ = ["crc8_j1850", "j1850_frame_crc", "toyota_checksum", "SCHEMES", "ChecksumFn"]

# ChecksumFn(frame_id, is_extended, dlc, covered_bytes) -> checksum byte
ChecksumFn = Callable[[int, bool, int, bytes], int]


def _j1850_table() -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return tuple(table)


# Hand-written: a 256-entry table makes this about 5x faster than crccheck's generic CRC class,
# and the reader runs it on every frame at up to 7,407 frames/s.
_J1850_TABLE = _j1850_table()


def crc8_j1850(data: bytes, crc: int = 0xFF) -> int:
    """CRC-8 SAE J1850: poly 0x1D, init 0xFF, final XOR 0xFF, not reflected."""
    table = _J1850_TABLE
    for byte in data:
        crc = table[crc ^ byte]
    return crc ^ 0xFF


def j1850_frame_crc(frame_id: int, is_extended: bool, dlc: int, covered: bytes) -> int:
    """The drive-by-wire kit's CRC: over the CAN ID as big-endian bytes, then the data."""
    id_bytes = frame_id.to_bytes(4 if is_extended else 2, "big")
    return crc8_j1850(id_bytes + bytes(covered))


def toyota_checksum(frame_id: int, is_extended: bool, dlc: int, covered: bytes) -> int:
    """Toyota's additive checksum: length + ID bytes + every data byte before the checksum."""
    return (dlc + (frame_id >> 8) + (frame_id & 0xFF) + sum(covered)) & 0xFF


SCHEMES: dict[str, ChecksumFn] = {
    "j1850": j1850_frame_crc,
    "toyota": toyota_checksum,
}
