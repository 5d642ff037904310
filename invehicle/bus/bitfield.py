"""Where a DBC signal's raw bits lie in a payload, so a checksum can be read, cleared and set.

A checksum byte is the easy case (one index). Honda's is the low nibble of the last byte, GM's
twelve bits straddle two bytes in Motorola order, so the E2E code needs the exact bit
positions of a signal. They are derived here from the DBC start bit, length and byte order,
the same rules cantools applies (hand-written because cantools keeps its bit layout private;
tests/bus/test_checksums.py checks every position against cantools' own encoder).
"""

from __future__ import annotations

from dataclasses import dataclass, field

__all__ = ["BitField", "field_of"]


@dataclass(frozen=True)
class BitField:
    """The raw bits of one signal: ``positions[k]`` = (byte index, bit index) of value bit k."""

    name: str
    positions: tuple[tuple[int, int], ...]
    # the byte index if the field is exactly one whole byte, value bit k at bit k; else -1
    byte: int = field(init=False)

    def __post_init__(self) -> None:
        whole = len(self.positions) == 8 and all(
            pos == (self.positions[0][0], k) for k, pos in enumerate(self.positions))
        object.__setattr__(self, "byte", self.positions[0][0] if whole else -1)

    @property
    def width(self) -> int:
        return len(self.positions)

    @property
    def bytes_used(self) -> frozenset[int]:
        return frozenset(b for b, _ in self.positions)

    @property
    def end(self) -> int:
        """One past the last byte the field touches: the payload must be at least this long."""
        return max(b for b, _ in self.positions) + 1

    def get(self, data: bytes | bytearray) -> int:
        """The field's raw value in ``data``."""
        value = 0
        for k, (byte, bit) in enumerate(self.positions):
            value |= ((data[byte] >> bit) & 1) << k
        return value

    def put(self, data: bytearray, value: int) -> None:
        """Write ``value`` (masked to the width) into ``data`` in place."""
        for k, (byte, bit) in enumerate(self.positions):
            if (value >> k) & 1:
                data[byte] |= 1 << bit
            else:
                data[byte] &= ~(1 << bit) & 0xFF

    def without(self, data: bytes | bytearray) -> bytearray:
        """A copy of ``data`` with the field's bits cleared (what a scheme sums or CRCs)."""
        out = bytearray(data)
        self.put(out, 0)
        return out


def field_of(signal) -> BitField:
    """The bit positions of a cantools signal, least significant bit first.

    Little endian (Intel): value bit k is payload bit ``start + k``. Big endian (Motorola):
    ``start`` names the most significant bit; the following bits run down to bit 0 of that
    byte, then on from bit 7 of the next byte.
    """
    positions: list[tuple[int, int]] = []
    if signal.byte_order == "little_endian":
        for k in range(signal.length):
            bit = signal.start + k
            positions.append((bit // 8, bit % 8))
    else:
        bit = signal.start
        msb_first = []
        for _ in range(signal.length):
            msb_first.append((bit // 8, bit % 8))
            bit = bit + 15 if bit % 8 == 0 else bit - 1
        positions = msb_first[::-1]
    return BitField(signal.name, tuple(positions))
