"""The bench PC's data acquisition: a recorder on the bus (``python -m daq record``), recordings
in HDF5 that a crash leaves readable, cycles counted as the test runs, rainflow counting after.

It imports dbc and firmware_py's configuration (the feedback force's areas), never hil or
plant_sim: it runs on the rig's bench PC beside the deployed firmware (extra ``daq``).
"""
