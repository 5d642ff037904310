"""The CRC and checksum implementations against the published test vectors (vehicle-bus.md)."""

import pytest

from invehicle.bus.e2e import crc8_j1850, j1850_frame_crc, toyota_checksum


@pytest.mark.parametrize("text, expected", [
    (b"", 0x00), (b"0", 0x71), (b"01", 0x28), (b"0123456789", 0x74), (b"123456789", 0x4B),
])
def test_crc8_j1850_vectors(text, expected):
    assert crc8_j1850(text) == expected


def test_crc_over_id_vectors():
    assert j1850_frame_crc(0, False, 0, b"") == 0xBE
    assert j1850_frame_crc(0, True, 0, b"") == 0x59


def test_toyota_checksum_matches_a_real_frame():
    # (46408.584948) can0 2E4#BE000000A9 T : STEERING_LKA, checksum in the last byte
    data = bytes.fromhex("BE000000A9")
    assert toyota_checksum(0x2E4, False, len(data), data[:-1]) == data[-1]
