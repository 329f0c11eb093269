"""CompiledMessage: cantools' pack/unpack of one DBC message, compiled to Python source once.

cantools 45.1 spends 5-60 µs per frame in ``Message.decode``/``encode`` (bitstruct formats, one
dict per step, a conversion object per signal, the strict checks). Here each signal becomes an
expression over one integer, the payload read with a single ``int.from_bytes`` per byte order
present (Intel signals from the little-endian integer, Motorola signals from the big-endian one),
and the message's four functions are generated as source and compiled at construction: 1-3 µs
per 8-byte frame of 4-6 signals (``python -m benchmarks codec``).

The results are those of cantools to the bit and to the Python type: raw values are scaled with
the same expressions on the same numbers (an ``int`` stays an ``int`` for an identity or integer
scaling, ``x * scale + offset`` keeps the sign of a zero), and physical values are rounded to raw
with cantools' rules (``round`` half to even after ``(v - offset) / scale``; for an integer scale
the exact ``divmod`` first). Encoding is cantools' ``strict=True, padding=False``: every signal,
no other key, within ``[minimum, maximum]`` widened by 1e-6 of a step, unless the raw value is in
the signal's value table; a value refused raises :class:`dbc.errors.EncodeError` (a ``ValueError``)
naming message and signal. The generated fast path only handles the common case; anything it does
not accept goes to a plain re-implementation of cantools' checks, which raises or packs exactly.

Differences from cantools: choice names (``str``, ``NamedSignalValue``) are refused (cantools
maps them to their number: pass the number); any ``Mapping`` is accepted (cantools wants a
``dict``); every refusal is an ``EncodeError``, also where cantools lets a ``KeyError``,
``ValueError`` or bitstruct's ``OverflowError`` (a raw value that does not fit its bits) through.
Multiplexed and container messages, signals longer than 64 bits and overlapping signals are
refused at construction.
"""

from __future__ import annotations

import math
import operator
import struct
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import cantools
from cantools.database.conversion import (
    BaseConversion,
    IdentityConversion,
    LinearConversion,
    LinearIntegerConversion,
)
from cantools.database.errors import DecodeError

from dbc.errors import EncodeError

# IEEE float signal length (bits) -> struct codes (of the float, of the unsigned int of that size)
_FLOAT_CODES = {16: ("e", "H"), 32: ("f", "I"), 64: ("d", "Q")}
_NUMBER_TYPES = (int, float)  # what cantools accepts as a physical value (plus subclasses)


@dataclass(frozen=True, slots=True)
class _Field:
    """One signal: where its bits are, and how cantools converts and range-checks it."""

    signal: cantools.database.can.Signal
    conversion: BaseConversion  # without choices: what cantools scales with
    word: str  # "le" or "be": the payload integer it is read from ("little"/"big" from_bytes)
    shift: int  # bit of its LSB in that integer
    length: int  # bits
    float_code: tuple[str, str] | None  # struct codes of an IEEE float signal, else None
    top: bool  # its MSB is the word's top bit: no mask needed on decode
    choices: frozenset | None  # raw values of the value table: they skip the range check
    low: float | None  # cantools' strict range: [minimum, maximum] widened by 1e-6 of a step
    high: float | None
    range_fits: bool  # a value within [low, high] (or a choice) always has a raw that fits its bits

    @property
    def name(self) -> str:
        return self.signal.name

    @property
    def mask(self) -> int:
        return (1 << self.length) - 1

    @property
    def signed(self) -> bool:
        return self.float_code is None and self.signal.is_signed


def _fields(message: cantools.database.can.Message) -> tuple[_Field, ...]:
    """The message's signals as fields; ValueError for what is not supported."""
    if message.is_container or message.is_multiplexed():
        raise ValueError("multiplexed messages are not supported")
    n_bits, used, fields = 8 * message.length, 0, []
    for s in message.signals:
        if not 1 <= s.length <= 64:
            raise ValueError(f"signal {s.name}: length {s.length} not in 1..64 bits")
        c = s.conversion
        conversion = BaseConversion.factory(c.scale, c.offset, None, c.is_float) if c.choices else c
        if type(conversion) not in (IdentityConversion, LinearIntegerConversion, LinearConversion):
            raise ValueError(f"signal {s.name}: {type(conversion).__name__} not supported")
        float_code = _FLOAT_CODES.get(s.length) if c.is_float else None
        if c.is_float and float_code is None:
            raise ValueError(f"signal {s.name}: float of {s.length} bits (16, 32 or 64)")
        if s.byte_order == "little_endian":
            word, shift = "le", s.start
        else:  # Motorola: start is the MSB, sawtooth numbered; count from the big-endian LSB
            word, shift = "be", n_bits - (8 * (s.start // 8) + 7 - s.start % 8) - s.length
        if shift < 0 or shift + s.length > n_bits:
            raise ValueError(f"signal {s.name} does not fit in message {message.name}")
        bits = ((1 << s.length) - 1) << shift
        if word == "be":  # the same bits in little-endian numbering
            bits = int.from_bytes(bits.to_bytes(message.length, "big"), "little")
        if used & bits:
            raise ValueError(f"signal {s.name} overlaps another signal of {message.name}")
        used |= bits
        tolerance = abs(c.scale) * 1e-6
        low = None if s.minimum is None else s.minimum - tolerance
        high = None if s.maximum is None else s.maximum + tolerance
        fields.append(_Field(s, conversion, word, shift, s.length, float_code,
                             top=shift + s.length == n_bits,
                             choices=frozenset(c.choices) if c.choices else None,
                             low=low, high=high,
                             range_fits=not c.is_float and _range_fits(s, low, high)))
    return tuple(fields)


def _range_fits(s: cantools.database.can.Signal, low, high) -> bool:
    """True if every int or float in [low, high], and every choice, has a raw value that fits the
    signal's bits (then the fast encoder checks the range only). Raw is monotonic in the value,
    and exact for both ints and floats below 2**52: the raws of the bounds bound all others."""
    bounds = (low, high, s.conversion.offset)
    if not all(type(x) in _NUMBER_TYPES and abs(x) < 2.0**52 for x in bounds):
        return False
    first = -(1 << (s.length - 1)) if s.is_signed else 0
    try:
        raws = [s.conversion.numeric_scaled_to_raw(low), s.conversion.numeric_scaled_to_raw(high),
                *(s.conversion.choices or ())]
    except ArithmeticError:  # a tiny or zero scale
        return False
    return all(type(r) is int and first <= r < first + (1 << s.length) for r in raws)


class _Source:
    """Python source of the generated functions and the names it refers to."""

    def __init__(self, namespace: dict):
        self.namespace = namespace
        self.texts: list[str] = []

    def const(self, value, hint: str) -> str:
        """``value`` as a literal when it is a plain finite number, else as a bound name."""
        if type(value) is int or (type(value) is float and math.isfinite(value)):
            return f"({value!r})"
        return self.bind(value, hint)

    def ieee(self, f: _Field, x: str, *, to_bits: bool) -> str:
        """Expression of the IEEE bits (an int) of the float ``x`` or, reversed, of the float of
        the bits ``x``: one ``struct`` pack and unpack."""
        float_code, uint_code = f.float_code
        first, second = (float_code, uint_code) if to_bits else (uint_code, float_code)
        pack = self.bind(struct.Struct(">" + first).pack, "pack")
        unpack = self.bind(struct.Struct(">" + second).unpack, "unpack")
        return f"{unpack}({pack}({x}))[0]"

    def bind(self, value, hint: str) -> str:
        name = f"_{hint}{len(self.namespace)}"
        self.namespace[name] = value
        return name

    def compile(self, name: str, args: str, lines: list[str]) -> Callable:
        text = f"def {name}({args}):\n" + "".join(f"    {line}\n" for line in lines)
        self.texts.append(text)
        exec(compile(text, f"<compiled {name}>", "exec"), self.namespace)  # noqa: S102 (own source)
        return self.namespace.pop(name)


class CompiledMessage:
    """Pack/unpack of one DBC message, compiled at construction from its cantools Message.

    ``decode``/``encode`` equal cantools' ``decode(data, decode_choices=False, scaling=True)`` and
    ``encode(values, scaling=True, padding=False, strict=True)`` (see the module docstring);
    ``decode_raw``/``encode_raw`` work on raw values (ints; floats for IEEE float signals) in
    ``signal_names`` order. ``source`` holds the generated code.
    """

    def __init__(self, message: cantools.database.can.Message):
        self.message = message
        self.frame_id: int = message.frame_id
        self.name: str = message.name
        self.length: int = message.length
        self._fields = _fields(message)
        self.signal_names: tuple[str, ...] = tuple(f.name for f in self._fields)
        self._words = sorted({f.word for f in self._fields})
        src = _Source({"_from_bytes": int.from_bytes, "_to_bytes": int.to_bytes,
                       "_get": operator.itemgetter(*self.signal_names or [""]),
                       "_numbers": frozenset(_NUMBER_TYPES), "_fit": self._fit,
                       "_encode_checked": self._encode_checked,
                       "_pack_checked": self._pack_checked})
        raws = [self._raw_expr(src, f) for f in self._fields]
        scaled = [self._scaled_expr(src, f, r) for f, r in zip(self._fields, raws)]
        self.decode = self._compile_decode(src, "decode", "{" + ", ".join(
            f"{f.name!r}: {e}" for f, e in zip(self._fields, scaled)) + "}")
        self.decode_raw = self._compile_decode(src, "decode_raw",
                                               f"({''.join(r + ', ' for r in raws)})")
        self.encode = self._compile_encode(src)
        self.encode_raw = self._compile_encode_raw(src)
        self.source = "\n".join(src.texts)

    def __repr__(self) -> str:
        return f"CompiledMessage({self.name!r}, 0x{self.frame_id:x}, {self.length} bytes)"

    # -- decode -------------------------------------------------------------------------------

    def _fit(self, data: bytes) -> bytes:
        """cantools' length rule: a longer payload is cut, a shorter one refused."""
        if len(data) < self.length:
            raise DecodeError(f"Wrong data size: {len(data)} instead of {self.length} bytes")
        return bytes(data[:self.length])

    @staticmethod
    def _raw_expr(src: _Source, f: _Field) -> str:
        """Expression of the raw value (int, or float for IEEE signals) read from ``le``/``be``."""
        e = f.word if not f.shift else f"{f.word} >> {f.shift}"
        if not f.top:
            e = f"{e} & {f.mask}"
        e = f"({e})"
        if f.float_code:
            return src.ieee(f, e, to_bits=False)
        if f.signed:
            half = 1 << (f.length - 1)
            return f"(({e} ^ {half}) - {half})"
        return e

    @staticmethod
    def _scaled_expr(src: _Source, f: _Field, raw: str) -> str:
        """cantools' ``raw_to_scaled``: the raw value itself, or ``raw * scale + offset``."""
        c = f.conversion
        if type(c) is IdentityConversion:
            return raw
        if type(c) is LinearIntegerConversion:  # ints: "* 1" and "+ 0" change nothing
            scale = "" if c.scale == 1 else f" * {src.const(c.scale, 'scale')}"
            offset = "" if c.offset == 0 else f" + {src.const(c.offset, 'offset')}"
            return f"({raw}{scale}{offset})"
        # floats: every operation kept (x * 0.1 + 0 turns -0.0 into 0.0, as in cantools)
        return f"({raw} * {src.const(c.scale, 'scale')} + {src.const(c.offset, 'offset')})"

    def _words_from(self, data: str) -> list[str]:
        return [f"{w} = _from_bytes({data}, {'little' if w == 'le' else 'big'!r})"
                for w in self._words]

    def _compile_decode(self, src: _Source, name: str, result: str) -> Callable:
        lines = [f"if len(data) != {self.length}:", "    data = _fit(data)",
                 *self._words_from("data"), f"return {result}"]
        return src.compile(name, "data", lines)

    # -- encode -------------------------------------------------------------------------------

    @staticmethod
    def _to_raw_lines(src: _Source, f: _Field, v: str, r: str) -> list[str]:
        """Statements setting ``r`` to cantools' ``numeric_scaled_to_raw(v)``."""
        c = f.conversion
        if type(c) is IdentityConversion:
            return [f"{r} = {v}" if c.is_float else f"{r} = round({v})"]
        # "- 0" (an int) changes no number; "- 0.0" would turn an int into a float first
        d = (v if type(c.offset) is int and c.offset == 0
             else f"({v} - {src.const(c.offset, 'offset')})")
        scale = src.const(c.scale, "scale")
        if type(c) is LinearConversion:
            return [f"{r} = {d} / {scale}" if c.is_float else f"{r} = round({d} / {scale})"]
        if c.scale == 1:  # divmod(d, 1) leaves d, or the remainder is not 0 and d / 1 == d
            return [f"{r} = round({d})"]
        return [f"{r} = {d}", f"q, m = divmod({r}, {scale})",  # exact for large ints
                f"{r} = round(q if m == 0 else {r} / {scale})"]

    def _pack_lines(self, src: _Source, raws: list[str], checked: list[bool]
                    ) -> tuple[list[str], list[str], str]:
        """(statements, expressions true when the raws of the ``checked`` fields fit their bits,
        expression of the payload: ``int.to_bytes`` refuses a word that is not an ``int``)."""
        lines, fits, words = [], [], {w: [] for w in self._words}
        for f, r, check in zip(self._fields, raws, checked):
            if f.float_code:
                bits = f"b{r}"
                lines.append(f"{bits} = {src.ieee(f, r, to_bits=True)}")
            else:
                bits = f"({r} & {f.mask})" if f.signed else r
                if check:
                    fits.append(f"not ({r} + {1 << (f.length - 1)}) >> {f.length}" if f.signed
                                else f"not {r} >> {f.length}")
            words[f.word].append(bits if not f.shift else f"{bits} << {f.shift}")
        n, (le, be) = self.length, (" | ".join(words.get(w) or ["0"]) for w in ("le", "be"))
        if "be" not in words:
            payload = f"_to_bytes({le}, {n}, 'little')"
        elif "le" not in words:
            payload = f"_to_bytes({be}, {n}, 'big')"
        else:
            le = f"_from_bytes(_to_bytes({le}, {n}, 'little'), 'big')"  # bytes reversed
            payload = f"_to_bytes({le} | {be}, {n}, 'big')"
        return lines, fits, payload

    def _get_line(self, mapping: str, names: list[str]) -> str:
        """Statement reading the values of every signal from ``mapping`` in one call."""
        if len(names) == 1:
            return f"{names[0]} = {mapping}[{self.signal_names[0]!r}]"
        return f"{', '.join(names)} = _get({mapping})" if names else "pass"

    def _compile_encode(self, src: _Source) -> Callable:
        n = len(self._fields)
        values, raws = [f"v{i}" for i in range(n)], [f"r{i}" for i in range(n)]
        lines, checks = [self._get_line("values", values)], [f"len(values) == {n}"]
        for f, v, r in zip(self._fields, values, raws):
            lines += self._to_raw_lines(src, f, v, r)
            checks.append(f"type({v}) in _numbers")
            within = " <= ".join([*([src.const(f.low, "low")] if f.low is not None else []), v,
                                  *([src.const(f.high, "high")] if f.high is not None else [])])
            if within != v:
                checks.append(f"({within} or {r} in {src.bind(f.choices, 'choices')})"
                              if f.choices else within)
        pack, fits, payload = self._pack_lines(src, raws, [not f.range_fits for f in self._fields])
        return self._compile_packer(src, "encode", "values", [*lines, *pack], [*checks, *fits],
                                    payload, "_encode_checked")

    def _compile_encode_raw(self, src: _Source) -> Callable:
        raws = [f"r{i}" for i in range(len(self._fields))]
        unpack = f"{''.join(r + ', ' for r in raws)}= raws" if raws else "() = raws"
        pack, fits, payload = self._pack_lines(src, raws, [True] * len(raws))
        return self._compile_packer(src, "encode_raw", "raws", [unpack, *pack], fits, payload,
                                    "_pack_checked")

    @staticmethod
    def _compile_packer(src: _Source, name: str, arg: str, lines: list[str], checks: list[str],
                        payload: str, fallback: str) -> Callable:
        """``lines``, then the payload if all checks hold, nothing raised; else ``fallback``."""
        test = ([f"if {' and '.join(checks)}:", f"    return {payload}"] if checks
                else [f"return {payload}"])
        body = ["try:", *(f"    {line}" for line in [*lines, *test]),
                "except Exception:", "    pass", f"return {fallback}({arg})"]
        return src.compile(name, arg, body)

    def _refuse(self, signal: str, problem: str) -> EncodeError:
        return EncodeError(self.name, signal, problem)

    def _encode_checked(self, values: Mapping[str, float | int]) -> bytes:
        """cantools' strict encoding step by step (the fast path's fallback): raise or pack."""
        if not isinstance(values, Mapping):
            raise self._refuse("*", f"values must be a mapping of signal names, not {values!r}")
        for f in self._fields:
            if values.get(f.name) is None:
                raise self._refuse(f.name, "required for encoding")
        for name in values:
            if name not in self.signal_names:
                raise self._refuse(name, "not a signal of the message")
        raws = []
        for f in self._fields:
            v, s = values[f.name], f.signal
            if not isinstance(v, _NUMBER_TYPES):
                raise self._refuse(f.name, f"{v!r} is not a number (int or float)")
            try:
                raw = s.conversion.numeric_scaled_to_raw(v)
            except (ArithmeticError, ValueError) as e:
                raise self._refuse(f.name, f"{v!r} has no raw value ({e})") from None
            if not (f.choices and raw in f.choices) and (
                    (f.low is not None and v < f.low) or (f.high is not None and v > f.high)):
                raise self._refuse(f.name, f"{v!r} is outside [{s.minimum}, {s.maximum}]")
            raws.append(raw)
        return self.encode_raw(raws)

    def _pack_checked(self, raws: Sequence[int | float]) -> bytes:
        """Raw values packed one by one (encode_raw's fallback): EncodeError for one not fitting."""
        if len(raws) != len(self._fields):
            raise self._refuse("*", f"{len(raws)} raw values for {len(self._fields)} signals")
        words = {"le": 0, "be": 0}
        for f, raw in zip(self._fields, raws):
            if f.float_code:
                bits = self._float_bits(f, raw)
            else:
                try:
                    bits = operator.index(raw)
                except TypeError:
                    raise self._refuse(f.name, f"raw value {raw!r} is not an integer") from None
                low = -(1 << (f.length - 1)) if f.signed else 0
                if not low <= bits <= low + f.mask:
                    raise self._refuse(f.name, f"raw value {bits} does not fit in {f.length} bits"
                                               f" ({'signed' if f.signed else 'unsigned'})")
            words[f.word] |= (bits & f.mask) << f.shift
        n = self.length
        le = int.from_bytes(words["le"].to_bytes(n, "little"), "big")
        return (le | words["be"]).to_bytes(n, "big")

    def _float_bits(self, f: _Field, raw: float) -> int:
        """IEEE bits of ``raw`` as bitstruct packs them (a float32 overflows to inf)."""
        code, uint = f.float_code
        try:
            x = float(raw)
            try:
                packed = struct.pack(">" + code, x)
            except OverflowError:
                if code != "f":
                    raise
                packed = struct.pack(">f", math.copysign(math.inf, x))
        except (TypeError, ValueError, OverflowError) as e:
            raise self._refuse(f.name, f"raw {raw!r} is not a float{f.length} ({e})") from None
        return struct.unpack(">" + uint, packed)[0]
