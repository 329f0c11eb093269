"""What every bus node of the bench needs, and nothing of the simulator or the HIL runner.

- :mod:`benchio.bus_spec`: ``--bus`` (socketcan:CH, local:CH, remote:URL) parsed and opened;
- :mod:`benchio.realtime`: memory locking, SCHED_FIFO, CPU pinning, GC, absolute deadlines,
  and the parent-death signal;
- :mod:`benchio.toml_schema`: a TOML file checked against declared keys (units in the names).

The firmware depends on this package and on ``dbc``; never on ``hil`` or ``plant_sim``.
"""
