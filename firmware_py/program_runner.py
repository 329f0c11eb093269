"""Playing a reference on the rig: the program position, the stop and resume tapers, block ends.

A :class:`ProgramRunner` plays a compiled test program (:class:`~firmware_py.program.Program`)
or any :class:`~firmware_py.reference.Reference` one control sample per :meth:`step`:

- RUNNING: the program position p advances one sample per step; F_ref is the program at p,
  started bumplessly from the force of the moment (``Reference.start_from``);
- a block that ends with ``hold`` pauses it there (PAUSED: the last F_ref held) until
  :meth:`resume`; a block that ends with ``stop`` tapers out and ends it (DONE at 0 N);
- :meth:`stop`: TAPER_OUT: the program plays on from p on a clock of its own while its value
  tapers to 0 N (a raised cosine over ``taper_s``), then STOPPED (F_ref = 0 N). p stays where the
  stop came;
- :meth:`resume` after a stop: TAPER_IN: the ``taper_s`` before p play again, rising from 0 to
  the full value, then RUNNING from p: the specimen sees the program go on where it stopped (a
  taper out still running ends first; a stop during the taper in tapers out from there);
- the cycles played during the tapers are counted apart (:attr:`taper_cycles`), never as the
  program's (:attr:`cycles`);
- after its last sample the program holds its last value (DONE).

The operator's hold is the bench state HOLD: the supervisor does not step the runner while it
holds, so the program goes on from the same position when it is active again. Pure: no clock,
no I/O; the same calls give the same values.
"""

from __future__ import annotations

from dataclasses import dataclass

from dbc.vocabulary import ProgramState
from firmware_py.reference import Reference, _raised_cosine

DEFAULT_TAPER_S = 1.0  # s, stop and resume tapers


class ProgramRunner:
    """See the module docstring. ``source``: a Program (cycles, block ends) or a Reference."""

    def __init__(self, source, *, f_start: float, taper_s: float = DEFAULT_TAPER_S):
        self.source = source
        self._program = None if isinstance(source, Reference) else source
        reference = source if isinstance(source, Reference) else ProgramReference(dt=source.dt, program=source)
        self._ref = reference.start_from(f_start)
        dt = reference.dt
        self.dt = dt
        self.n_taper = max(1, round(taper_s / dt))
        self.p = 0  # program position [samples]
        self.state = ProgramState.RUNNING
        self.taper_cycles = 0  # cycles played during tapers (not the program's)
        self._cycles_of = getattr(source, "cycles_done", None)
        self._ends = dict(source.pauses()) if hasattr(source, "pauses") else {}  # position -> "hold" | "stop"
        self._length = reference.length
        self._last = (float(f_start), 0.0)
        # a taper: it plays positions _from + tau, scaled from _scale0 to _scale1 over _n samples
        self._tau = self._n = self._from = 0
        self._scale0 = self._scale1 = 1.0
        self._final = False  # the taper out ends the program (a block that stops)
        self._flat: float | None = None  # a taper of this held value instead of the program

    # -- what the bench PC reads ------------------------------------------------------------------
    @property
    def cycles(self) -> int:
        """The program's completed cycles (cyclic and sweep periods; tapers not counted)."""
        return 0 if self._cycles_of is None else self._cycles_of(self.p)

    @property
    def time_left_s(self) -> float | None:
        """Program time left at full amplitude [s] (None: endless)."""
        return None if self._length is None else max(0, self._length - self.p) * self.dt

    @property
    def scale(self) -> float:
        """The taper's scale of the moment: 1 running, 0 stopped, between in a taper."""
        return self._scale_now()

    @property
    def resumable(self) -> bool:
        return self.state != ProgramState.DONE

    # -- the operator's commands --------------------------------------------------------------------
    def stop(self) -> None:
        """Taper to 0 N (from the scale of the moment) and wait there; nothing if already stopping."""
        if self.state in (ProgramState.RUNNING, ProgramState.TAPER_IN):
            self._taper_out(final=False)
        elif self.state == ProgramState.PAUSED:  # the held value tapers (the next block has not begun)
            self._taper_out(final=False, flat=True)

    def resume(self) -> bool:
        """Go on: from a block end's pause at once, from a stop by the taper in (a taper out
        still running ends first: call again). False when done."""
        if self.state == ProgramState.PAUSED:
            self.state = ProgramState.RUNNING
        elif self.state == ProgramState.STOPPED and not self._final:
            # the taper's length before p (held at the program's start if p is nearer to it)
            self._count_taper(max(0, self.p - self.n_taper), self.p)
            self._start_taper(ProgramState.TAPER_IN, self.p - self.n_taper, self.n_taper, 0.0, 1.0)
        return self.resumable

    # -- one sample ---------------------------------------------------------------------------------
    def step(self) -> tuple[float, float]:
        """(F_ref [N], dF_ref/dt [N/s]) of this sample."""
        state = self.state
        if state == ProgramState.RUNNING:
            end = self._ends.pop(self.p, None)
            if end == "hold":
                self.state = ProgramState.PAUSED
                return self._held()
            if end == "stop":
                self._taper_out(final=True, flat=True)
                return self._taper_step()
            if self._length is not None and self.p >= self._length:
                self.state = ProgramState.DONE  # the program's end level (a ramp's target), held
                end = self._program.value(self.p) if self._program is not None else self._ref.value(self.p)
                self._last = (end[0], 0.0)
                return self._last
            self._last = self._ref.value(self.p)
            self.p += 1
            return self._last
        if state in (ProgramState.TAPER_OUT, ProgramState.TAPER_IN):
            return self._taper_step()
        if state == ProgramState.STOPPED:
            return 0.0, 0.0
        return self._held()  # PAUSED, DONE

    # -- internals ------------------------------------------------------------------------------------
    def _held(self) -> tuple[float, float]:
        self._last = (self._last[0], 0.0)
        return self._last

    def _scale_now(self) -> float:
        if self.state in (ProgramState.TAPER_OUT, ProgramState.TAPER_IN):
            w = _raised_cosine(self._tau / self._n)[0]
            return self._scale0 + (self._scale1 - self._scale0) * w
        return 0.0 if self.state == ProgramState.STOPPED else 1.0

    def _taper_out(self, *, final: bool, flat: bool = False) -> None:
        """To 0 N from the scale of the moment: the program playing on (its cycles counted apart),
        or (``flat``) the value held at a block end."""
        scale = self._scale_now()
        # from the position playing now: p, or where a taper in had got to (p not reached yet)
        start = max(0, self._from + self._tau) if self.state == ProgramState.TAPER_IN else self.p
        self._final = final
        self._start_taper(ProgramState.TAPER_OUT, start, self.n_taper, scale, 0.0)
        self._flat = self._last[0] if flat else None
        if not flat:
            self._count_taper(start, start + self.n_taper)

    def _start_taper(self, state: ProgramState, start: int, n: int, scale0: float, scale1: float) -> None:
        self.state, self._from, self._n, self._tau = state, start, n, 0
        self._scale0, self._scale1 = scale0, scale1
        self._flat = None

    def _count_taper(self, start: int, end: int) -> None:
        if self._cycles_of is not None:
            self.taper_cycles += self._cycles_of(end) - self._cycles_of(start)

    def _taper_step(self) -> tuple[float, float]:
        tau, n = self._tau, self._n
        if tau >= n:  # the taper is over
            if self.state == ProgramState.TAPER_IN:
                self.state = ProgramState.RUNNING
                return self.step()
            self.state = ProgramState.DONE if self._final else ProgramState.STOPPED
            self._last = (0.0, 0.0)
            return self._last
        if self._flat is not None:
            f, rate = self._flat, 0.0
        elif self._from + tau < 0:  # a taper in before the program's start: its first value
            f, rate = self._ref.value(0)[0], 0.0
        else:
            f, rate = self._ref.value(self._from + tau)
        w, dw_ds = _raised_cosine(tau / n)
        span = self._scale1 - self._scale0
        scale = self._scale0 + span * w
        self._tau = tau + 1
        self._last = (f * scale, rate * scale + f * span * dw_ds / (n * self.dt))
        return self._last


@dataclass(frozen=True, kw_only=True, eq=False)
class ProgramReference(Reference):
    """A compiled :class:`~firmware_py.program.Program` as a Reference: ``value(p)``."""

    program: object  # firmware_py.program.Program

    @property
    def length(self) -> int | None:
        return self.program.length

    def _at(self, k: int) -> tuple[float, float]:
        return self.program.value(k)
