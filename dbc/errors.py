"""The codec's exceptions: one family for frames failing a check, one for values refused to send.

A received frame that cannot be trusted raises a :class:`FrameError` subclass naming the frame and
the check that failed; the receiver treats it as no sample (the firmware's timeout then acts). A
value that cannot be sent (out of the DBC's range, not finite, an unknown choice) raises
:class:`EncodeError`, a ``ValueError``, naming frame and signal.
"""

from __future__ import annotations


class FrameError(Exception):
    """A received frame failed a check. ``frame``: its name (or hex id); ``check``: which check."""

    check = "frame"

    def __init__(self, frame: str, problem: str):
        self.frame = frame
        self.problem = problem
        super().__init__(f"frame {frame}: {self.check} check failed: {problem}")


class UnknownFrameError(FrameError):
    """A frame id (or frame type: extended, remote, error, FD) that the DBC does not define."""

    check = "identifier"


class UnexpectedFrameError(FrameError):
    """A valid frame handed to the decoder of another frame."""

    check = "frame type"


class FrameLengthError(FrameError):
    """A payload whose length is not the DBC's DLC for that frame."""

    check = "length"

    def __init__(self, frame: str, *, expected: int, received: int):
        self.expected = expected
        self.received = received
        super().__init__(frame, f"{received} data bytes, the DBC defines {expected}")


class E2ECrcError(FrameError):
    """E2E CRC mismatch: the payload was corrupted, or sent with another data ID (masquerade)."""

    check = "E2E CRC"


class E2ECounterError(FrameError):
    """E2E alive counter out of sequence. ``kind``: 'repeated' (same counter again) or 'skipped'
    (more frames lost than tolerated, or a stale frame replayed)."""

    check = "E2E counter"

    def __init__(self, frame: str, *, kind: str, previous: int, received: int, lost: int,
                 tolerated: int):
        self.kind = kind
        self.previous = previous
        self.received = received
        self.lost = lost
        self.tolerated = tolerated
        if kind == "repeated":
            problem = f"counter {received} repeated (a repeated or stuck frame)"
        else:
            problem = (f"counter jumped {previous} -> {received}: {lost} frames lost, at most "
                       f"{tolerated} tolerated (or a stale frame)")
        super().__init__(frame, problem)


class SignalRangeError(FrameError):
    """A frame with a valid CRC whose signal decodes outside the DBC's range or value table."""

    check = "signal range"


class SampleMismatchError(FrameError):
    """The sensor frames of one sample do not belong together. ``kind``: 'missing' (a frame of
    the sample never came), 'interrupted' (a frame of another sample came first) or 'conflict'
    (two frames of one kind for one sample: a replayed or repeated frame)."""

    check = "sample assembly"

    def __init__(self, frame: str, problem: str, *, kind: str = "missing"):
        self.kind = kind
        super().__init__(frame, problem)


class EncodeError(ValueError):
    """A value the codec refuses to send, naming frame and signal (never clipped silently)."""

    def __init__(self, frame: str, signal: str, problem: str):
        self.frame = frame
        self.signal = signal
        self.problem = problem
        super().__init__(f"cannot encode {frame}.{signal}: {problem}")
