"""AUTOSAR E2E profile 1 for our frames, through the ``autosar-e2e`` package (no hand-written CRC).

Profile 1 layout (the library's and the DBC's): byte 0 = CRC-8 SAE J1850 over the 16-bit data ID
(mode BOTH: low byte, high byte) and bytes 1..DLC-1; low nibble of byte 1 = alive counter 0..14.
The sender advances the counter by one per frame, modulo 15. The receiver (:class:`CounterCheck`)
accepts a counter that advanced by 1..1+max_lost and refuses a repeated one or a larger jump
(frames lost beyond tolerance, or a stale frame replayed).
"""

from __future__ import annotations

from e2e.p01 import E2E_P01_DATAID_BOTH, e2e_p01_check, e2e_p01_protect

from dbc.errors import E2ECounterError

PROFILE = "P01"
COUNTER_MODULO = 15  # profile 1 alive counter 0..14 (15 is not used)
CRC_SIGNAL = "E2E_CRC"
COUNTER_SIGNAL = "E2E_Counter"
CRC_START_BIT, CRC_LENGTH = 0, 8  # byte 0
COUNTER_START_BIT, COUNTER_LENGTH = 8, 4  # low nibble of byte 1


def protect(payload: bytes, data_id: int) -> bytes:
    """The payload (counter already encoded, byte 0 = 0) with its profile-1 CRC in byte 0."""
    buffer = bytearray(payload)
    e2e_p01_protect(buffer, data_id, data_id_mode=E2E_P01_DATAID_BOTH, increment_counter=False)
    return bytes(buffer)


def protected(payload: bytes, data_id: int) -> bytearray:
    """:func:`protect` into a new bytearray (what a can.Message holds), one copy fewer."""
    buffer = bytearray(payload)
    e2e_p01_protect(buffer, data_id, data_id_mode=E2E_P01_DATAID_BOTH, increment_counter=False)
    return buffer


def crc_is_valid(payload: bytes, data_id: int) -> bool:
    """True when byte 0 is the profile-1 CRC of the payload under ``data_id``."""
    return e2e_p01_check(bytearray(payload), data_id, data_id_mode=E2E_P01_DATAID_BOTH)


class CounterCheck:
    """A receiver's alive-counter state, one last counter per frame id.

    The first frame of an id is accepted (synchronisation). A counter equal to the last raises
    'repeated' and keeps the state; a jump of more than ``max_lost + 1`` raises 'skipped' and
    resynchronises on the received counter, so the next in-sequence frame is accepted again.
    ``lost`` counts the frames lost within tolerance, per frame id.
    """

    def __init__(self, *, max_lost: int):
        if not 0 <= max_lost <= COUNTER_MODULO - 2:
            raise ValueError(f"max_lost must be in 0..{COUNTER_MODULO - 2}, got {max_lost}")
        self.max_lost = max_lost
        self._last: dict[int, int] = {}
        self.lost: dict[int, int] = {}

    def check(self, frame_id: int, frame_name: str, counter: int) -> None:
        last = self._last.get(frame_id)
        if last is None:
            self._last[frame_id] = counter
            return
        delta = (counter - last) % COUNTER_MODULO
        if delta == 0:
            raise E2ECounterError(frame_name, kind="repeated", previous=last, received=counter,
                                  lost=0, tolerated=self.max_lost)
        self._last[frame_id] = counter
        if delta - 1 > self.max_lost:
            raise E2ECounterError(frame_name, kind="skipped", previous=last, received=counter,
                                  lost=delta - 1, tolerated=self.max_lost)
        if delta > 1:
            self.lost[frame_id] = self.lost.get(frame_id, 0) + delta - 1

    def accept_next(self, frame_id: int, counter: int) -> bool:
        """The common case of :meth:`check`, taken at once: ``counter`` is the last one plus 1
        (True, and it is the last now). False changes nothing; :meth:`check` then decides."""
        last = self._last.get(frame_id)
        if last is not None and (counter - last) % COUNTER_MODULO == 1:
            self._last[frame_id] = counter
            return True
        return False

    def reset(self, frame_id: int | None = None) -> None:
        """Forget the last counter of one frame id (or of all): the next frame resynchronises."""
        if frame_id is None:
            self._last.clear()
        else:
            self._last.pop(frame_id, None)
