"""The vehicle bus: any python-can bus, DBC codec with end-to-end checks, reader, log I/O.

Modules (import them directly; nothing is loaded here so ``invehicle dump`` stays light):
``spec`` (open a bus from ``INTERFACE:CHANNEL``), ``dbc`` (load DBC files), ``e2e`` (J1850 CRC,
Toyota checksum), ``counter`` (rolling counters), ``codec`` (encode with counter and checksum),
``validate`` (one verdict per frame), ``reasons`` (rejection reasons, health counters),
``reader`` (the live Notifier listener), ``replay`` (drift-free log player), ``logio``
(python-can readers and writers, tolerant of bad lines).
"""
