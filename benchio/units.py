"""Engineering units of the bench's files and command lines, in SI: the one table of them.

bar, mm, l, l/min, kN appear only at the edges (TOML key names, CLI flags, reports); each edge
multiplies by the constant here once.
"""

BAR = 1e5  # Pa
MM = 1e-3  # m
LITRE = 1e-3  # m^3
L_PER_MIN = 1e-3 / 60.0  # m^3/s
KN = 1e3  # N
MS = 1e-3  # s
PERCENT = 1e-2  # normalised spool position
