"""Which channels of a log are the vehicle bus: a decision, never a silent nothing.

A profile names its vehicle-bus channel (``can0``) for logs that hold several buses. A log of
one bus often calls it something else: ``candump -L vcan0`` writes ``vcan0``, a recording of
a udp_multicast bus names its group. Reading such a log with the profile's channel alone
would reject every frame as ``other_channel`` and end with "accepted 0". So:

* if the log has any of the wanted channels, those are the vehicle bus;
* else if it has exactly one channel, that one is (and a note says so, on one line);
* else it is refused, naming the channels found and the ``--channel`` that picks one.

The first frames usually settle it (the wanted channel appears at once); only a log without
it is scanned for all its channels (candump text by a regular expression over the file).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from itertools import islice

from ..errors import ConfigError
from .logio import LogReader

__all__ = ["ChannelChoice", "choose_channels", "PEEK_FRAMES"]

PEEK_FRAMES = 2000


@dataclass(frozen=True)
class ChannelChoice:
    """The channels to accept (None: every one), and a note for the user if one is due."""

    channels: frozenset[str] | None
    note: str | None = None


def choose_channels(path, wanted: Iterable[str] | None, *, explicit: bool = False,
                    option: str = "--channel NAME", example: str = "--channel {}",
                    everything: str = ", or --channel all") -> ChannelChoice:
    """Decide for the log at ``path``; ``explicit``: the user named ``wanted`` (an absent
    channel is then refused rather than replaced). ``option``, ``example`` and ``everything``
    word the refusal for the command's own option."""
    if wanted is None:
        return ChannelChoice(None)
    wanted = frozenset(wanted)
    peek = LogReader(path, max_kept_problems=0)
    if any(str(m.channel) in wanted for m in islice(peek, PEEK_FRAMES)):
        return ChannelChoice(wanted)
    found = LogReader(path, max_kept_problems=0).channels()
    names = ", ".join(sorted(wanted))
    if found & wanted or not found:
        return ChannelChoice(wanted)
    listed = ", ".join(sorted(found))
    if len(found) == 1 and not explicit:
        (only,) = found
        return ChannelChoice(frozenset(found),
                             f"{path}: its one channel {only!r} is read as the vehicle bus "
                             f"(the profile names {names}; {option} picks another)")
    raise ConfigError(f"{path}: none of its channels ({listed}) is {names}: pass {option}, "
                      f"e.g. {example.format(sorted(found)[0])}{everything}")
