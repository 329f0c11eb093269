"""The bench's device state machine after CiA 408 (fluid power): a table of named transitions.

    NOT_READY --initialised--> INIT --sensors_valid--> DISABLED --enable--> HOLD --activate--> ACTIVE
                                                          ^  <----disable----  |  <----hold-----  |
                                                          |                    +----disable-------+
                                                        reset
                                                          |
        any of INIT, DISABLED, HOLD, ACTIVE, FAULT_HOLD --fault--> FAULT_REACTION --reaction_disable--> FAULT_DISABLED
                                                                    (and again)  --reaction_hold-----> FAULT_HOLD
        FAULT_HOLD --disable--> FAULT_DISABLED;  FAULT_DISABLED, FAULT_HOLD --reset--> DISABLED
        every state --shutdown--> STOPPED

A transition happens only through :meth:`BenchStateMachine.fire` with one of :class:`Event`; an
event the table does not hold for the current state is refused (returns False, nothing changes).
The caller decides *whether* to fire (guards: valid feedback, hydraulics, the enable edge, a
cleared cause); this module only knows *where* each event leads. Pure: the clock is passed in.
"""

from __future__ import annotations

from enum import Enum

from dbc.vocabulary import BenchState


class Event(Enum):
    INITIALISED = "initialised"  # the configuration is loaded and valid
    SENSORS_VALID = "sensors_valid"  # the first valid sensor sample arrived
    ENABLE = "enable"  # bench PC: close the loop (holding the force of the moment)
    ACTIVATE = "activate"  # bench PC: follow the reference (bumpless from the held force)
    HOLD = "hold"  # bench PC: hold the force (or position) of the moment
    DISABLE = "disable"  # bench PC: valve 0, driver off
    FAULT = "fault"  # a detector or a communication check tripped
    REACTION_DISABLE = "reaction_disable"  # the reaction ended with the valve disabled
    REACTION_HOLD = "reaction_hold"  # the reaction ended holding, loop closed
    RESET = "reset"  # bench PC: acknowledge the fault (its cause has cleared)
    SHUTDOWN = "shutdown"  # the firmware ends


S = BenchState
TRANSITIONS: dict[tuple[BenchState, Event], BenchState] = {
    (S.NOT_READY, Event.INITIALISED): S.INIT,
    (S.INIT, Event.SENSORS_VALID): S.DISABLED,
    (S.DISABLED, Event.ENABLE): S.HOLD,
    (S.HOLD, Event.ACTIVATE): S.ACTIVE,
    (S.ACTIVE, Event.HOLD): S.HOLD,
    (S.HOLD, Event.DISABLE): S.DISABLED,
    (S.ACTIVE, Event.DISABLE): S.DISABLED,
    (S.INIT, Event.FAULT): S.FAULT_REACTION,
    (S.DISABLED, Event.FAULT): S.FAULT_REACTION,
    (S.HOLD, Event.FAULT): S.FAULT_REACTION,
    (S.ACTIVE, Event.FAULT): S.FAULT_REACTION,
    (S.FAULT_HOLD, Event.FAULT): S.FAULT_REACTION,
    (S.FAULT_REACTION, Event.FAULT): S.FAULT_REACTION,
    (S.FAULT_REACTION, Event.REACTION_DISABLE): S.FAULT_DISABLED,
    (S.FAULT_REACTION, Event.REACTION_HOLD): S.FAULT_HOLD,
    (S.FAULT_HOLD, Event.DISABLE): S.FAULT_DISABLED,
    (S.FAULT_DISABLED, Event.RESET): S.DISABLED,
    (S.FAULT_HOLD, Event.RESET): S.DISABLED,
    **{(state, Event.SHUTDOWN): S.STOPPED for state in BenchState if state is not S.STOPPED},
}

LOOP_CLOSED = frozenset({S.HOLD, S.ACTIVE, S.FAULT_REACTION, S.FAULT_HOLD})  # the law drives the valve
FAULTED = frozenset({S.FAULT_REACTION, S.FAULT_DISABLED, S.FAULT_HOLD})


class BenchStateMachine:
    """The current state, when it was entered, and the transitions so far (for the log)."""

    __slots__ = ("state", "entered_at", "history")

    def __init__(self, now: float):
        self.state = BenchState.NOT_READY
        self.entered_at = now
        self.history: list[tuple[float, BenchState, Event, BenchState]] = []

    def can(self, event: Event) -> bool:
        return (self.state, event) in TRANSITIONS

    def fire(self, event: Event, now: float) -> bool:
        """Take the transition ``event`` names from the current state; False if there is none.
        The history keeps the last 1000 transitions at most: a 1001st drops the oldest 500."""
        target = TRANSITIONS.get((self.state, event))
        if target is None:
            return False
        self.history.append((now, self.state, event, target))
        if len(self.history) > 1000:
            del self.history[:500]
        self.state, self.entered_at = target, now
        return True

    @property
    def loop_closed(self) -> bool:
        return self.state in LOOP_CLOSED

    @property
    def faulted(self) -> bool:
        return self.state in FAULTED
