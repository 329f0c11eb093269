"""The codec's hot path: a frame's field values decoded and encoded by one generated function.

:meth:`BenchCodec.decode <dbc.codec.BenchCodec.decode>` checks a frame, has the compiled packer
build a dict of its signals, maps that dict field by field through closures and builds the
frame's dataclass; :meth:`~dbc.codec.BenchCodec.encode` does the reverse. That is right for every
frame and costs ~12-16 µs per frame on the bench PC. A firmware answering three sensor frames
per millisecond wants less, so for each frame of the DBC two functions are generated from the
codec's own field table at start-up, with the very expressions of
:class:`~dbc.compiled_message.CompiledMessage` (cantools' bits, scaling and rounding):

- ``decode_values(msg)``: the frame's field values, a tuple in the order of the frame type's
  dataclass fields, exactly those :meth:`BenchCodec.decode(msg, check_counter=False)
  <dbc.codec.BenchCodec.decode>` puts in the dataclass; or ``None`` whenever one of its checks
  (frame kind, length, CRC, ranges, value tables, the counter's range) would refuse the frame,
  and then the full decode raises the error that names the check;
- ``encode_values(values, counter)``: the payload (CRC byte 0) of the strict encoding of those
  field values with that alive counter, as :meth:`BenchCodec.encode <dbc.codec.BenchCodec.encode>`
  packs it; or ``None`` when a value is not the plain common case (a float or int that is finite
  and within range, a bool, a known choice name), and then the full encode decides (it raises,
  or packs an unusual but valid value such as a numpy float).

Neither touches the E2E counter state; the codec does (:meth:`~dbc.codec.BenchCodec.decode_values`,
:meth:`~dbc.codec.BenchCodec.encode_values`). ``tests/test_codec_fast_path.py`` checks both, bit
for bit and type for type, against the full codec and cantools over random frames and values.
"""

from __future__ import annotations

import math
from collections.abc import Callable

from cantools.database.conversion import IdentityConversion, LinearConversion, LinearIntegerConversion
from e2e.p01 import e2e_p01_check

from dbc import e2e_protection as e2e
from dbc.compiled_message import CompiledMessage, _Source

# Field kinds (the codec's): how a dataclass field maps to its signal.
SI, BOOL, CHOICE, INT, INDEX = "si", "bool", "choice", "int", "index"


def _plain(signal_field) -> bool:
    """True when cantools' scaled value of the signal is already the Python type the codec's
    field decoder converts it to: an ``int`` for an integer mapping, a ``float`` for a linear one."""
    return type(signal_field.conversion) in (IdentityConversion, LinearIntegerConversion) and not \
        signal_field.float_code


def compile_values_codec(frame_name: str, packer: CompiledMessage, data_id: int,
                         fields) -> tuple[Callable, Callable, str]:
    """``(decode_values, encode_values, source)`` of one frame; ``fields``: the codec's field
    table (objects with ``name``, ``signal``, ``kind``, ``unit``, ``tolerance``), in the order of
    the frame type's dataclass fields."""
    src = _Source({"_from_bytes": int.from_bytes, "_to_bytes": int.to_bytes, "_bytearray": bytearray,
                   "_crc_ok": e2e_p01_check, "_float": float, "_int": int, "_bool": bool, "_isfinite": math.isfinite,
                   "_numbers": frozenset((int, float))})
    by_signal = {f.name: f for f in packer._fields}
    decode = _compile_decode(src, frame_name, packer, by_signal, data_id, fields)
    encode = _compile_encode(src, packer, by_signal, fields)
    return decode, encode, "\n".join(src.texts)


def _compile_decode(src: _Source, frame_name: str, packer: CompiledMessage, by_signal: dict,
                    data_id: int, fields) -> Callable:
    """The checks of ``BenchCodec._checked_frame`` and ``_field_values`` in one function; every
    refusal returns None (the full decode names it)."""
    n = packer.length
    lines = ["if msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id or msg.is_fd:",
             "    return None",
             "data = msg.data",  # e2e_p01_check wants a mutable buffer; it does not write to it
             f"if type(data) is not _bytearray or len(data) != {n} or not _crc_ok(data, {data_id}):",
             "    return None",
             *packer._words_from("data")]
    counter = CompiledMessage._raw_expr(src, by_signal[e2e.COUNTER_SIGNAL])
    lines += [f"if {counter} >= {e2e.COUNTER_MODULO}:", "    return None"]
    ranges, results = [], []
    for i, f in enumerate(fields):
        cf = by_signal[f.signal.name]
        lines.append(f"s{i} = {CompiledMessage._scaled_expr(src, cf, CompiledMessage._raw_expr(src, cf))}")
        s = f"s{i}"
        if f.kind in (SI, INT):
            half = abs(f.signal.conversion.scale) / 2
            ranges.append(f"{src.const(f.signal.minimum - half, 'lo')} <= {s} <= "
                          f"{src.const(f.signal.maximum + half, 'hi')}")
        if f.kind == SI:
            x = s if type(cf.conversion) is LinearConversion and not cf.float_code else f"_float({s})"
            if f.unit.per_si != 1:
                x = f"{x} / {f.unit.per_si!r}"
            elif f.unit.si_per != 1:
                x = f"{x} * {f.unit.si_per!r}"
            results.append(x)
        elif f.kind in (INT, INDEX):
            results.append(s if _plain(cf) else f"_int({s})")
        elif f.kind == BOOL:
            results.append(f"_bool({s})")
        else:  # CHOICE
            names = {int(number): str(name) for number, name in f.signal.conversion.choices.items()}
            lines += [f"c{i} = {src.bind(names, 'names')}.get({s})", f"if c{i} is None:", "    return None"]
            results.append(f"c{i}")
    if ranges:
        lines += [f"if not ({' and '.join(ranges)}):", "    return None"]
    lines.append(f"return ({''.join(r + ', ' for r in results)})")
    return src.compile(f"decode_{frame_name}", "msg", lines)


def _compile_encode(src: _Source, packer: CompiledMessage, by_signal: dict, fields) -> Callable:
    """The plain case of the codec's field encoders, then the compiled packer's own statements and
    checks on those values (its ``encode`` inlined: cantools' rounding, its strict range, the
    bits); anything they refuse returns None (the full encode then raises or packs it)."""
    lines = [f"{''.join(f'x{i}, ' for i in range(len(fields)))}= values" if fields else "() = values"]
    signals = []
    for i, f in enumerate(fields):
        x, d = f"x{i}", f"d{i}"
        s = f.signal
        if f.kind == SI:
            scaled = f"_float({x})"
            if f.unit.per_si != 1:
                scaled = f"{scaled} * {f.unit.per_si!r}"
            elif f.unit.si_per != 1:
                scaled = f"{scaled} / {f.unit.si_per!r}"
            lines += [f"if (type({x}) is not float and type({x}) is not int) or not _isfinite({x}):",
                      "    return None",
                      f"{d} = {scaled}",
                      f"if not {src.const(s.minimum - f.tolerance, 'lo')} <= {d} <= "
                      f"{src.const(s.maximum + f.tolerance, 'hi')}:",
                      "    return None"]
        elif f.kind in (INT, INDEX):
            lines += [f"if type({x}) is not int:", "    return None"]
            if f.kind == INDEX:
                lines.append(f"{d} = {x} % {1 << s.length}")
            else:
                lines += [f"if not {src.const(s.minimum - f.tolerance, 'lo')} <= {x} <= "
                          f"{src.const(s.maximum + f.tolerance, 'hi')}:", "    return None",
                          f"{d} = {x}"]
        elif f.kind == BOOL:
            lines += [f"if {x} is True:", f"    {d} = 1", f"elif {x} is False:", f"    {d} = 0",
                      "else:", "    return None"]
        else:  # CHOICE
            numbers_of = {str(name): int(number) for number, name in s.conversion.choices.items()}
            lines += [f"{d} = {src.bind(numbers_of, 'numbers')}.get({x}) if type({x}) is str else None",
                      f"if {d} is None:", "    return None"]
        signals.append(f"{s.name!r}: {d}")
    value_of = {f.signal.name: f"d{i}" for i, f in enumerate(fields)}
    value_of.update({e2e.COUNTER_SIGNAL: "counter", e2e.CRC_SIGNAL: "0"})
    packing, checks, raws = [], [], []
    for i, cf in enumerate(packer._fields):  # CompiledMessage._compile_encode, on our values
        v, r = value_of[cf.name], f"r{i}"
        raws.append(r)
        packing += CompiledMessage._to_raw_lines(src, cf, v, r)
        checks.append(f"type({v}) in _numbers")
        within = " <= ".join([*([src.const(cf.low, "low")] if cf.low is not None else []), v,
                              *([src.const(cf.high, "high")] if cf.high is not None else [])])
        if within != v:
            checks.append(f"({within} or {r} in {src.bind(cf.choices, 'choices')})" if cf.choices else within)
    pack, fits, payload = packer._pack_lines(src, raws, [not cf.range_fits for cf in packer._fields])
    lines += ["try:", *(f"    {line}" for line in [*packing, *pack]),
              f"    if {' and '.join([*checks, *fits])}:", f"        return {payload}",
              "except Exception:", "    pass", "return None"]
    return src.compile(f"encode_{packer.name}", "values, counter", lines)
