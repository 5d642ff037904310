"""Any DBC, no vehicle profile: a codec for inspecting a bus or a log (``dump/decode --dbc``).

The DBC is loaded leniently (non-strict: overlapping signals, unparseable comments and
unflagged 29-bit IDs are accepted and reported, see :mod:`.dbc`), so a user's first look at a
new car needs no edited DBC. End-to-end checks apply where they are known: opendbc names each
DBC after its make and calls the protecting signals ``CHECKSUM`` and ``COUNTER``, and its
parser chooses the checksum by the file name's prefix; the same rule is applied here
(:data:`BY_PREFIX`), so frames get their ``bad_crc``/``bad_counter`` verdicts. ``e2e`` names
a scheme to use instead, or ``"none"``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from ..errors import ConfigError
from .codec import E2EConfig, MessageCodec, message_spec
from .dbc import load_dbc_report
from .e2e import SCHEMES, VW_MQB_DATA_IDS

__all__ = ["Inspection", "inspect_dbc", "BY_PREFIX"]

# DBC file name prefix -> (scheme, checksum signal, counter signal, counter policy)
BY_PREFIX: dict[tuple[str, ...], tuple[str, str, str, str]] = {
    ("honda_", "acura_"): ("honda", "CHECKSUM", "COUNTER", "increment"),
    ("toyota_", "lexus_"): ("toyota", "CHECKSUM", "COUNTER", "increment"),
    ("vw_mqb",): ("vw_mqb", "CHECKSUM", "COUNTER", "increment"),
    ("vw_pq",): ("vw_pq", "CHECKSUM", "COUNTER", "increment"),
    ("subaru_global_",): ("subaru", "CHECKSUM", "COUNTER", "increment"),
    # opendbc's pre-global Subaru DBCs call it Checksum; opendbc's parser checks none of them
    # (its car code computes the sum for the ES_ messages it sends), every Steering frame of
    # a real pre-global car passes it (tests/fixtures/subaru_motec)
    ("subaru_outback_2015", "subaru_outback_2019", "subaru_forester_2017",
     "_subaru_preglobal"): ("subaru_preglobal", "Checksum", "COUNTER", "increment"),
    ("dbw",): ("j1850", "CRC", "RC", "changed"),  # this project's drive-by-wire kit
}


@dataclass
class Inspection:
    """A codec for a DBC, and what the user should know about how it was read."""

    codec: MessageCodec
    notes: list[str]


def inspect_dbc(path: str | Path, e2e: str | None = None) -> Inspection:
    """Load ``path`` leniently with the E2E checks its name implies (or ``e2e``)."""
    path = Path(path)
    loaded = load_dbc_report(path, strict=False)
    notes = list(loaded.skipped[:5])
    if len(loaded.skipped) > 5:
        notes.append(f"{path}: ... {len(loaded.skipped) - 5} more lines left out")
    if loaded.encoding not in ("utf-8", "utf-8-sig", "cp1252"):
        notes.append(f"{path}: read as {loaded.encoding} (neither UTF-8 nor cp1252)")
    rule = _rule(path.name, e2e)
    configs: dict[str, E2EConfig] = {}
    if rule is not None:
        scheme, checksum, counter, policy = rule
        unchecked = []
        for message in loaded.db.messages:
            names = {s.name: s for s in message.signals}
            has_checksum = checksum in names and not names[checksum].multiplexer_ids
            has_counter = counter in names and not names[counter].multiplexer_ids
            if scheme == "vw_mqb" and has_checksum and message.frame_id not in VW_MQB_DATA_IDS:
                unchecked.append(message.name)
                has_checksum = False
            if has_checksum or has_counter:
                config = E2EConfig(
                    checksum=scheme if has_checksum else None,
                    checksum_signal=checksum if has_checksum else None,
                    counter_signal=counter if has_counter else None, counter_policy=policy)
                try:
                    message_spec(message, config)
                except ConfigError:  # its CHECKSUM does not fit the scheme: not checked
                    unchecked.append(message.name)
                    continue
                configs[message.name] = config
        notes.append(f"{path}: E2E checks: {scheme} checksum ({checksum}) and {policy} "
                     f"counter ({counter}) on {len(configs)} message(s)"
                     f"{'' if e2e else ' (from the file name; --e2e none turns them off)'}")
        if unchecked:
            shown = ", ".join(unchecked[:4]) + (", ..." if len(unchecked) > 4 else "")
            notes.append(f"{path}: {len(unchecked)} message(s) with {checksum} that the "
                         f"{scheme} scheme cannot check (layout, or no data ID known): "
                         f"{shown}")
    return Inspection(MessageCodec(loaded.db, configs), notes)


def _rule(name: str, e2e: str | None) -> tuple[str, str, str, str] | None:
    if e2e == "none":
        return None
    if e2e is not None:
        if e2e not in SCHEMES:
            raise ConfigError(f"--e2e {e2e!r}: unknown scheme (known: {', '.join(SCHEMES)}, "
                              f"none)")
        for rule in BY_PREFIX.values():
            if rule[0] == e2e:
                return rule
        return (e2e, "CHECKSUM", "COUNTER", "increment")
    for prefixes, rule in BY_PREFIX.items():
        if name.lower().startswith(prefixes):
            return rule
    return None
