"""µs per frame to decode and encode every message of bench.dbc: cantools vs CompiledMessage.

cantools is called as the codec calls it (``decode(data, decode_choices=False, scaling=True)``,
``encode(values, strict=True)``); the compiled path must give the same results (the tests check
it) in <= 3 µs for an 8-byte frame of 4-6 signals. The inputs are random in-range physical values
(ints for the integer signals) and their payloads; each call is timed alone with
``perf_counter_ns`` (that overhead, printed first, is included), both implementations side by side.
"""

from __future__ import annotations

import os
import random
import statistics
import time
from functools import partial

from dbc.compiled_message import CompiledMessage
from dbc.database import load_database

FRAMES = 500  # distinct inputs per message
REPEATS = 5


def random_values(message, rng: random.Random) -> dict[str, int | float]:
    """In-range physical values, ints for the signals with an integer raw-to-physical map."""
    values = {}
    for s in message.signals:
        x = rng.uniform(s.minimum, s.maximum)
        integer = s.conversion.scale == 1 and not s.conversion.is_float
        values[s.name] = round(x) if integer else x
    return values


def call_times_us(function, inputs) -> list[float]:
    clock, times = time.perf_counter_ns, []
    for _ in range(REPEATS):
        for x in inputs:
            t0 = clock()
            function(x)
            times.append((clock() - t0) * 1e-3)
    return sorted(times)


def median_p99(times: list[float]) -> tuple[float, float]:
    return statistics.median(times), times[int(0.99 * (len(times) - 1))]


def main() -> None:
    rng = random.Random(1)
    print(f"codec, {FRAMES} random in-range frames x {REPEATS} per message, µs per call "
          f"median/p99, load average {os.getloadavg()[0]:.2f} (1 min)")
    overhead = median_p99(call_times_us(len, [""] * FRAMES))[0]
    print(f"timer and call overhead (a builtin called alone): {overhead:.2f} µs")
    columns = "".join(f"{op + ' cantools':>16s}{'compiled':>16s}{'ratio':>6s}"
                      for op in ("decode", "encode"))
    print(f"{'message':18s} {'sig':>3s} {'B':>2s}{columns}")
    for message in load_database().messages:
        compiled = CompiledMessage(message)
        values = [random_values(message, rng) for _ in range(FRAMES)]
        payloads = [message.encode(v, strict=True) for v in values]
        row = f"{message.name:18s} {len(message.signals):3d} {message.length:2d}"
        for reference, fast, inputs in (
                (partial(message.decode, decode_choices=False, scaling=True), compiled.decode,
                 payloads),
                (partial(message.encode, strict=True), compiled.encode, values)):
            (ref_median, ref_p99), (median, p99) = (median_p99(call_times_us(f, inputs))
                                                    for f in (reference, fast))
            row += (f"{ref_median:9.2f}/{ref_p99:6.2f}{median:9.2f}/{p99:6.2f}"
                    f" {ref_median / median:4.1f}x")
        print(row)
    print(f"load average at the end {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
