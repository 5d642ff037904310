"""The vehicle bus: any python-can bus, DBC codec with end-to-end checks, reader, log I/O.

Modules (import them directly; nothing is loaded here so ``invehicle dump`` stays light):
``spec`` (open a bus from ``INTERFACE:CHANNEL``), ``dbc`` (load DBC files: encoding, file:line
errors, lenient mode), ``inspect`` (any DBC without a profile, E2E by opendbc's naming),
``bitfield`` (where a signal's bits lie), ``e2e`` (checksum schemes by name), ``counter``
(rolling counters), ``codec`` (encode with counter and checksum), ``validate`` (one verdict
per frame), ``reasons`` (rejection reasons, health counters), ``reader`` (the live Notifier
listener), ``replay`` (drift-free log player), ``logio`` (every log format, tolerant of bad
lines), ``candump`` and ``textlog`` (its text readers), ``writers`` (log writers that count
what a format cannot hold), ``channels`` (which channel of a log is the vehicle bus),
``timeline`` (outliers and clock steps in a log's time), ``framestream`` (a log through the
validator, with a lost-frames line).
"""
