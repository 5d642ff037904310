"""Safety (engage state machine, limits, watchdogs) and the fixed-rate steering commander.

control/ is the only writer of steering commands, and every command it writes is the safety
layer's: the commander asks :class:`~invehicle.control.safety.Safety` at each tick.
"""
