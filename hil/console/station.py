"""The operator console's model of the station: what the operator asked for, what the bus says.

:class:`Station` is plain state, no I/O and no clock: the operator's requests become the bench
PC's frames (:meth:`Station.frames`, sent every 100 ms by the bus link, the heartbeat), and the
bus's rows (daq.acquisition) and supervisor frames become the panel's view
(:meth:`Station.view`), the scope's min/max buckets (:class:`ScopeBuckets`) and the meters
(:class:`Meter`). SI inside; kN and bar only in what the page shows.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from daq.channels import column
from daq.cycle_counter import MeanCrossingCycleCounter
from dbc import BenchCommand, BenchReference
from dbc.frames import READINGS, AmplitudeControl, LawAdaptation, LoopTiming, ProgramStatus, SupervisorStatus
from dbc.vocabulary import FIRST_DETECTOR, BenchState, FaultCode

SCOPE_SIGNALS = ("f_ref", "f_feedback", "f_error", "u_v", "x_v", "p_a", "p_b", "p_s", "x_p")
UNITS_SHOWN = {"f_ref": ("kN", 1e-3), "f_feedback": ("kN", 1e-3), "f_error": ("kN", 1e-3), "u_v": ("-", 1.0),
               "x_v": ("-", 1.0), "p_a": ("bar", 1e-5), "p_b": ("bar", 1e-5), "p_s": ("bar", 1e-5),
               "x_p": ("mm", 1e3)}
_SAMPLE_COLUMNS = {name: column("samples", name) for name in ("k", "f_ref", "f_feedback", "f_error", "u_v", "x_v",
                                                              "p_a", "p_b", "p_s", "x_p")}
_SAMPLE_REF = column("samples", "f_ref")
_P_S = column("samples", "p_s")
_STATUS_REF, _STATUS_ERR = column("status", "f_ref"), column("status", "f_error")
_STATUS_STATE, _STATUS_FAULT = column("status", "state"), column("status", "fault_code")
LAWS = ("pi", "comp1", "comp2", "ff")  # BenchCommand.ControllerLaw, taken at Enable
RESET_PULSE_FRAMES = 3  # heartbeats that carry ResetFault = 1 (the firmware acts on its rise)


class ConsoleRequestError(ValueError):
    """An operator request the console refuses (the page shows the message)."""


class ScopeBuckets:
    """Min/max of each signal over the samples since the last :meth:`take` (one display update):
    every control sample reaches the screen, as the envelope of its bucket. The page draws each
    bucket as two points, at its first and last sample: ``first``, the extreme the signal reached
    first, then ``second``, the other (a falling signal: its max, then its min), so that the trace
    keeps the signal's direction. A sample that follows lost ones (``after_gap``) closes the bucket
    and opens one with ``gap_before``: the page breaks the trace there rather than draw a line
    across samples it never got."""

    def __init__(self):
        self._closed: list[dict] = []
        self._clear()

    def _clear(self) -> None:
        self._gap_before = False
        self._lo: dict[str, float] = {}
        self._hi: dict[str, float] = {}
        self._lo_at: dict[str, int] = {}
        self._hi_at: dict[str, int] = {}
        self._n = 0
        self._t0: float | None = None
        self._t1: float | None = None

    def add(self, t: float, values: dict[str, float], *, after_gap: bool = False) -> None:
        if after_gap:
            if self._t0 is not None:
                self._closed.append(self._bucket())
                self._clear()
            self._gap_before = True
        if self._t0 is None:
            self._t0 = t
        self._t1 = t
        n = self._n = self._n + 1
        lo, hi = self._lo, self._hi
        for name, x in values.items():
            if not math.isfinite(x):
                continue
            if name not in lo or x < lo[name]:
                lo[name] = x
                self._lo_at[name] = n
            if name not in hi or x > hi[name]:
                hi[name] = x
                self._hi_at[name] = n

    def take(self) -> list[dict]:
        """The buckets since the last take, as the page draws them ([] if no sample came; more
        than one where samples were lost), and a fresh one."""
        out, self._closed = self._closed, []
        if self._t0 is not None:
            out.append(self._bucket())
        self._clear()
        return out

    def _bucket(self) -> dict:
        lo, hi, lo_at, hi_at = self._lo, self._hi, self._lo_at, self._hi_at
        rising = {name: lo_at[name] <= hi_at[name] for name in lo}
        return {"t0": self._t0, "t1": self._t1, "min": lo, "max": hi, "gap_before": self._gap_before,
                "first": {name: lo[name] if up else hi[name] for name, up in rising.items()},
                "second": {name: hi[name] if up else lo[name] for name, up in rising.items()}}


class Meter:
    """A test controller's meter of one signal: current, min, max since reset, and peak, valley,
    mean and amplitude of the last cycle (mean crossings, daq.cycle_counter)."""

    def __init__(self, signal: str, *, min_range: float = 1000.0):
        self.signal = signal
        self.min_range = min_range
        self.reset()

    def reset(self) -> None:
        self.current = self.min = self.max = math.nan
        self.cycle = None
        self._counter = MeanCrossingCycleCounter(min_range=self.min_range)

    def add(self, x: float, k: int, t: float) -> None:
        if not math.isfinite(x):
            return
        self.current = x
        self.min = x if not x >= self.min else self.min
        self.max = x if not x <= self.max else self.max
        cycle = self._counter.add(x, k, t)
        if cycle is not None:
            self.cycle = cycle

    def view(self) -> dict:
        c = self.cycle
        return {"signal": self.signal, "current": self.current, "min": self.min, "max": self.max,
                "peak": c.peak if c else None, "valley": c.valley if c else None,
                "mean": c.mean if c else None, "amplitude": c.amplitude if c else None,
                "cycles": self._counter.cycles}


@dataclass
class Requests:
    """What the operator asked for (the bench PC's frames follow from it)."""

    power: str = "off"  # "off" | "low" | "high"
    enable: bool = False
    hold: bool = True  # enabled and holding until a program starts
    program_id: int = 0
    program_stop: bool = False
    parameters: dict[str, float] | None = None  # the program's [parameters] the operator set (SI), or its own
    setup_mode: bool = False
    setpoint_n: float = 0.0
    reset_frames: int = 0  # heartbeats still to carry ResetFault


@dataclass
class Station:
    """The console's station: requests in, frames out; rows and frames in, the view out.

    ``law``, ``switch``, ``feedback``: the loop the bench PC selects (the firmware's config).
    ``programs``: {id: name} of the test programs the firmware loaded (the same files).
    """

    law: str
    switch: str = "spool"
    feedback: str = "pressure"
    programs: dict[int, str] = field(default_factory=dict)
    parameters: dict[int, dict[str, float]] = field(default_factory=dict)  # each program's [parameters], SI
    dt: float = 1e-3
    requests: Requests = field(default_factory=Requests)
    scope: ScopeBuckets = field(default_factory=ScopeBuckets)
    meter: Meter = field(default_factory=lambda: Meter("f_feedback"))
    status: tuple | None = None  # the newest ControllerStatus row (daq.channels.STATUS)
    supervisor: SupervisorStatus | None = None
    program: ProgramStatus | None = None
    timing: LoopTiming | None = None  # the firmware's per-sample processing time (10 Hz)
    corrections: LawAdaptation | None = None  # the ff law's k_v estimate (10 Hz while it adapts)
    amplitude_control: AmplitudeControl | None = None  # the program's amplitude control (10 Hz while on)
    first_out: int = 0
    message: str = ""
    samples: int = 0
    samples_lost: int = 0  # samples the console never got (a gap in the sample index)
    _last_k: int | None = None
    _f_ref: float = math.nan
    _p_s: float = math.nan
    _f_error: float = math.nan

    # --- operator requests ---------------------------------------------------------------------
    def request(self, action: str, **args) -> None:
        """One operator action (the page's buttons); ConsoleRequestError if it is refused."""
        r = self.requests
        if action == "power":
            level = args.get("level")
            if level not in ("off", "low", "high"):
                raise ConsoleRequestError(f"power level {level!r}: off, low or high")
            r.power = level
        elif action == "law":
            law = args.get("law")
            if law not in LAWS:
                raise ConsoleRequestError(f"law {law!r}: one of {', '.join(LAWS)}")
            if r.enable:
                raise ConsoleRequestError("the law is chosen before Enable (disable first)")
            self.law = law
        elif action == "enable":
            r.enable, r.hold = True, True
        elif action == "disable":
            r.enable, r.program_stop = False, False
        elif action == "hold":
            r.hold = True
        elif action == "start":
            pid = int(args.get("program_id", 0))
            if pid not in self.programs:
                raise ConsoleRequestError(f"no test program {pid} (loaded: {sorted(self.programs) or 'none'})")
            if not r.enable:
                raise ConsoleRequestError("enable the loop first")
            r.parameters = self._parameters(pid, args.get("parameters"))
            r.program_id, r.hold, r.program_stop, r.setup_mode = pid, False, False, False
        elif action == "resume":
            if not r.enable:
                raise ConsoleRequestError("enable the loop first")
            r.hold = False
        elif action == "stop_program":
            r.program_stop = True
        elif action == "resume_program":
            r.program_stop = False
        elif action == "reset":
            if not self.reset_allowed():
                raise ConsoleRequestError("reset: no latched fault, or its cause is still present")
            r.reset_frames = RESET_PULSE_FRAMES
        elif action == "setup_mode":
            on = bool(args.get("on"))
            if on and r.enable and not r.hold:
                raise ConsoleRequestError("set-up mode: hold the test first")
            r.setup_mode = on
        elif action == "setpoint":
            if not r.setup_mode:
                raise ConsoleRequestError("a manual set point needs set-up mode, entered on purpose")
            value = float(args.get("kn", math.nan)) * 1e3
            if not math.isfinite(value) or abs(value) > 150e3:
                raise ConsoleRequestError("set point: a force within +-150 kN")
            r.setpoint_n, r.program_id, r.hold = value, 0, False
        elif action == "reset_meters":
            self.meter.reset()
        else:
            raise ConsoleRequestError(f"unknown action {action!r}")
        self.message = ""

    def _parameters(self, pid: int, given) -> dict[str, float] | None:
        """The operator's values of the program's [parameters] (kN, Hz on the page; SI here)."""
        if not given:
            return None
        declared = self.parameters.get(pid, {})
        values = dict(declared)
        for name, value in dict(given).items():
            if name not in declared:
                raise ConsoleRequestError(f"program {pid} has no parameter {name!r} (it has: "
                                          f"{', '.join(declared) or 'none'})")
            x = float(value) * (1.0 if name == "frequency" else 1e3)
            if not math.isfinite(x):
                raise ConsoleRequestError(f"parameter {name}: a number")
            values[name] = x
        return values

    def reset_allowed(self) -> bool:
        """A latched fault whose causes are all gone (the page greys Reset out otherwise)."""
        if self.status is None or BenchState(self.status[_STATUS_STATE]).name not in ("FAULT_DISABLED", "FAULT_HOLD"):
            return False
        sup = self.supervisor
        return sup is not None and sup.active_detectors == 0 and sup.invalid_sensors == 0

    def frames(self) -> tuple[BenchCommand, BenchReference]:
        """The heartbeat's two frames for the requests of the moment (a reset pulse counts down)."""
        r = self.requests
        manual = r.setup_mode and r.program_id == 0
        params = r.parameters if not manual and r.program_id else None
        command = BenchCommand(enable=r.enable, law=self.law, switch=self.switch, feedback=self.feedback,
                               reference_mode="hold" if manual else "scenario", scenario_id=r.program_id,
                               hold=r.hold or (r.program_id == 0 and not manual), hydraulic_request=r.power,
                               stop_program=r.program_stop, reset_fault=r.reset_frames > 0,
                               program_parameters=params is not None)
        if r.reset_frames > 0:
            r.reset_frames -= 1
            if r.reset_frames == 0:
                r.enable = False  # after a reset the firmware wants a new Enable edge
        if params is not None:
            return command, BenchReference(amplitude=params.get("amplitude", 0.0), frequency=params.get("frequency", 1.0),
                                           offset=params.get("offset", 0.0))
        return command, BenchReference(amplitude=0.0, frequency=1.0, offset=r.setpoint_n if manual else 0.0)

    # --- what the bus says ---------------------------------------------------------------------
    def take_row(self, table: str, row: tuple) -> None:
        if table == "samples":
            c = _SAMPLE_COLUMNS
            k = row[c["k"]]
            t = k * self.dt
            f = row[c["f_feedback"]]
            values = {name: row[i] for name, i in c.items() if name != "k"}
            if math.isnan(row[_SAMPLE_REF]):  # unanswered, or a rig's valve frame: the status's (100 Hz)
                values["f_ref"], values["f_error"] = self._f_ref, self._f_error
            last, self._last_k = self._last_k, k
            gap = last is not None and k != last + 1
            if gap and k > last:
                self.samples_lost += k - last - 1
            self.scope.add(t, values, after_gap=gap)
            self.meter.add(f if self.meter.signal == "f_feedback" else values.get(self.meter.signal, math.nan), k, t)
            self.samples += 1
            self._p_s = row[_P_S]
        elif table == "status":
            self.status = row
            self._f_ref, self._f_error = row[_STATUS_REF], row[_STATUS_ERR]
            self.first_out = row[_STATUS_FAULT]  # ControllerStatus.FaultCode: the latched first-out cause

    def take_frame(self, frame) -> None:
        if isinstance(frame, SupervisorStatus):
            self.supervisor = frame
            r = self.requests
            if frame.refused_request == "enable" and r.enable and frame.refusal_reason != "not_ready":
                r.enable = False  # the button shows what the firmware did; pressing again is a new edge
                self.message = f"enable refused: {frame.refusal_reason}"
            elif frame.refused_request == "activate" and not r.hold:
                r.hold = True
                self.message = f"start refused: {frame.refusal_reason}"
        elif isinstance(frame, ProgramStatus):
            self.program = frame
        elif isinstance(frame, LoopTiming):
            self.timing = frame
        elif isinstance(frame, LawAdaptation):
            self.corrections = frame
        elif isinstance(frame, AmplitudeControl):
            self.amplitude_control = frame

    def view(self) -> dict:
        """The station panel as the page shows it."""
        s, sup, prog, r = self.status, self.supervisor, self.program, self.requests
        state = BenchState(s[_STATUS_STATE]).name.lower() if s else "no controller"
        detectors = []
        if sup is not None:
            bits = sup.active_detectors
            detectors = [FaultCode(FIRST_DETECTOR + i).name.lower() for i in range(32)
                         if bits >> i & 1 and FIRST_DETECTOR + i in FaultCode._value2member_map_]
        invalid = [name for i, name in enumerate(READINGS) if sup is not None and sup.invalid_sensors >> i & 1]
        return {
            "state": state,
            "first_out": FaultCode(self.first_out).name.lower() if self.first_out in FaultCode._value2member_map_
            else str(self.first_out),
            "fault_latched": state.startswith("fault"),
            "reset_allowed": self.reset_allowed(),
            "hydraulics": sup.hydraulic_state if sup else "?",
            "supply_bar": self._p_s * 1e-5 if math.isfinite(self._p_s) else None,
            "trip_action": sup.trip_action if sup else "none",
            "refused": f"{sup.refused_request}: {sup.refusal_reason}" if sup and sup.refused_request != "none" else "",
            "active_detectors": detectors,
            "invalid_sensors": invalid,
            "law": self.law,
            "requests": {"power": r.power, "enable": r.enable, "hold": r.hold, "program_id": r.program_id,
                         "program_stop": r.program_stop, "setup_mode": r.setup_mode,
                         "setpoint_kn": r.setpoint_n / 1e3},
            "program": {"state": prog.state, "id": prog.program_id, "cycles": prog.cycles,
                        "time_left_s": prog.time_left_s} if prog else None,
            "programs": {str(k): v for k, v in sorted(self.programs.items())},
            "parameters": None if r.parameters is None else {k: v * (1.0 if k == "frequency" else 1e-3)
                                                             for k, v in r.parameters.items()},
            "f_ref_kn": self._f_ref / 1e3 if math.isfinite(self._f_ref) else None,
            "meter": self.meter.view(),
            "samples": self.samples,
            "samples_lost": self.samples_lost,
            "timing": None if self.timing is None else {
                "median_us": self.timing.median_us, "p99_us": self.timing.p99_us, "max_us": self.timing.max_us,
                "deadline_misses": self.timing.deadline_misses},
            "corrections": self._corrections(),
            "message": self.message,
        }

    def _corrections(self) -> str:
        """The loop's corrections in words ('' when none is on)."""
        c, a = self.corrections, self.amplitude_control
        parts = []
        if a is not None:
            lead = f", phase {math.degrees(a.phase_lead):+.2f} deg" if a.mode == "amplitude_phase" else ""
            parts.append(f"{a.mode.replace('_', ' / ')}: gain {a.amplitude_gain:.4f}{lead}, "
                         f"mean {a.mean_correction / 1e3:+.3f} kN")
        if c is not None and (c.kv_ratio != 1.0 or c.kv_adapting):
            parts.append(f"k_v / k_vC {c.kv_ratio:.4f}" + (" (adapting)" if c.kv_adapting else " (frozen)"))
        return "; ".join(parts)
