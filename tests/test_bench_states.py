"""The CiA 408-style device state machine: every transition of the table, every refusal, the records."""

import itertools

import pytest
from hypothesis import given
from hypothesis import strategies as st

from dbc.vocabulary import BenchState
from firmware_py.bench_states import FAULTED, LOOP_CLOSED, TRANSITIONS, BenchStateMachine, Event

S, E = BenchState, Event

# The transitions as the module docstring (and SAFETY.md) draw them, written out by hand.
DRAWN = {
    (S.NOT_READY, E.INITIALISED): S.INIT,
    (S.INIT, E.SENSORS_VALID): S.DISABLED,
    (S.DISABLED, E.ENABLE): S.HOLD,
    (S.HOLD, E.ACTIVATE): S.ACTIVE,
    (S.HOLD, E.DISABLE): S.DISABLED,
    (S.ACTIVE, E.HOLD): S.HOLD,
    (S.ACTIVE, E.DISABLE): S.DISABLED,
    (S.INIT, E.FAULT): S.FAULT_REACTION,
    (S.DISABLED, E.FAULT): S.FAULT_REACTION,
    (S.HOLD, E.FAULT): S.FAULT_REACTION,
    (S.ACTIVE, E.FAULT): S.FAULT_REACTION,
    (S.FAULT_HOLD, E.FAULT): S.FAULT_REACTION,
    (S.FAULT_REACTION, E.FAULT): S.FAULT_REACTION,  # "(and again)": an escalation
    (S.FAULT_REACTION, E.REACTION_DISABLE): S.FAULT_DISABLED,
    (S.FAULT_REACTION, E.REACTION_HOLD): S.FAULT_HOLD,
    (S.FAULT_HOLD, E.DISABLE): S.FAULT_DISABLED,
    (S.FAULT_DISABLED, E.RESET): S.DISABLED,
    (S.FAULT_HOLD, E.RESET): S.DISABLED,
    **{(state, E.SHUTDOWN): S.STOPPED for state in (
        S.NOT_READY, S.INIT, S.DISABLED, S.HOLD, S.ACTIVE, S.FAULT_REACTION, S.FAULT_DISABLED, S.FAULT_HOLD)},
}
PAIRS = list(itertools.product(BenchState, Event))


def machine_in(state: BenchState, now: float = 1.0) -> BenchStateMachine:
    m = BenchStateMachine(now)
    m.state = state
    return m


def test_the_table_is_the_drawing():
    assert TRANSITIONS == DRAWN


def entries(table):
    return pytest.mark.parametrize("source, event, target", [(s, e, t) for (s, e), t in table.items()],
                                   ids=[f"{s.name}-{e.name}" for s, e in table])


def check_taken(source, event, target):
    m = machine_in(source)
    assert m.can(event)
    assert m.fire(event, 2.5) is True
    assert (m.state, m.entered_at) == (target, 2.5)
    assert m.history == [(2.5, source, event, target)]


@entries(TRANSITIONS)
def test_every_entry_of_the_table_is_taken_and_recorded(source, event, target):
    check_taken(source, event, target)


@entries(DRAWN)
def test_every_drawn_transition_is_taken_and_recorded(source, event, target):
    check_taken(source, event, target)


@pytest.mark.parametrize("state, event", [p for p in PAIRS if p not in DRAWN],
                         ids=[f"{s.name}-{e.name}" for s, e in PAIRS if (s, e) not in DRAWN])
def test_every_other_event_is_refused_and_changes_nothing(state, event):
    m = machine_in(state, now=1.0)
    assert not m.can(event)
    assert m.fire(event, 2.0) is False
    assert (m.state, m.entered_at, m.history) == (state, 1.0, [])


@pytest.mark.parametrize("state", list(BenchState))
def test_shutdown_from_every_state_ends_stopped(state):
    m = machine_in(state)
    m.fire(E.SHUTDOWN, 3.0)
    assert m.state == S.STOPPED
    assert m.fire(E.SHUTDOWN, 4.0) is False and m.state == S.STOPPED  # and there it stays


def test_the_loop_closed_and_faulted_sets():
    assert LOOP_CLOSED == {S.HOLD, S.ACTIVE, S.FAULT_REACTION, S.FAULT_HOLD}  # the law drives the valve
    assert FAULTED == {S.FAULT_REACTION, S.FAULT_DISABLED, S.FAULT_HOLD}
    for state in BenchState:
        m = machine_in(state)
        assert (m.loop_closed, m.faulted) == (state in LOOP_CLOSED, state in FAULTED)


def test_a_fresh_machine_is_not_ready_since_its_creation():
    m = BenchStateMachine(now=7.0)
    assert (m.state, m.entered_at, m.history) == (S.NOT_READY, 7.0, [])


def test_the_history_records_a_run_in_order():
    m = BenchStateMachine(0.0)
    path = [E.INITIALISED, E.SENSORS_VALID, E.ENABLE, E.ACTIVATE, E.FAULT, E.REACTION_HOLD, E.RESET, E.SHUTDOWN]
    for i, event in enumerate(path):
        assert m.fire(event, float(i))
    m.fire(E.ENABLE, 99.0)  # refused: not recorded
    states = [S.NOT_READY, S.INIT, S.DISABLED, S.HOLD, S.ACTIVE, S.FAULT_REACTION, S.FAULT_HOLD, S.DISABLED,
              S.STOPPED]
    assert m.history == [(float(i), states[i], e, states[i + 1]) for i, e in enumerate(path)]
    assert m.entered_at == float(len(path) - 1)


def test_the_history_stays_bounded_and_keeps_the_newest():
    """At most the last 1000 transitions: when a 1001st comes, the oldest 500 go (the log's
    memory stays flat over a long test)."""
    m = machine_in(S.HOLD)
    lengths = []
    for i in range(3000):
        m.fire(E.ACTIVATE if m.state == S.HOLD else E.HOLD, float(i))
        lengths.append(len(m.history))
    assert lengths == [n if n <= 1000 else 501 + (n - 1001) % 500 for n in range(1, 3001)]
    assert m.history[-1] == (2999.0, S.ACTIVE, E.HOLD, S.HOLD)
    assert [t for t, *_ in m.history] == [float(i) for i in range(3000 - len(m.history), 3000)]


@given(st.lists(st.sampled_from(list(Event)), max_size=60))
def test_any_event_sequence_follows_the_drawing(events):
    m = BenchStateMachine(0.0)
    expected = S.NOT_READY
    for i, event in enumerate(events):
        taken = m.fire(event, float(i))
        assert taken == ((expected, event) in DRAWN)
        expected = DRAWN.get((expected, event), expected)
        assert m.state == expected
