"""The local bus at the end of a peer: what a node sent just before it left must still arrive.

A node that stops (the firmware after a run's last sample) sends its last frames (the valve to 0,
a 'stopped' status) and closes. Two ways those frames were lost: the closing socket still held
frames sent to it (a unix socket then resets its peer, which loses everything queued), and a send
to the gone peer (the bench PC's heartbeat) closed the connection before its frames were read.
"""

from __future__ import annotations

import multiprocessing
import os
import threading
import time

import can

FRAMES = 100


def _leaver(channel: str, ready, done) -> None:
    """Join, let the others send to us unread, send FRAMES frames, leave."""
    bus = can.Bus(interface="local", channel=channel)
    ready.set()
    time.sleep(0.3)
    for i in range(FRAMES):
        bus.send(can.Message(arbitration_id=i, data=b"x"))
    bus.shutdown()
    done.set()


def _run(channel: str, keep_sending: bool) -> int:
    ctx = multiprocessing.get_context("spawn")
    ready, done = ctx.Event(), ctx.Event()
    listener = can.Bus(interface="local", channel=channel)
    try:
        child = ctx.Process(target=_leaver, args=(channel, ready, done))
        child.start()
        assert ready.wait(30)
        stop = threading.Event()

        def heartbeat():  # frames to the leaver, before, while and after it leaves
            while not stop.is_set():
                listener.send(can.Message(arbitration_id=0x700, data=b"y"))
                time.sleep(0.0005 if keep_sending else 0.05)

        sender = threading.Thread(target=heartbeat)
        sender.start()
        assert done.wait(30)
        child.join(30)
        time.sleep(0.05)
        stop.set()
        sender.join()
        got = 0
        while (msg := listener.recv(0.2)) is not None:
            got += msg.arbitration_id < FRAMES
        return got
    finally:
        listener.shutdown()


def test_the_last_frames_of_a_peer_that_leaves_holding_unread_frames_arrive():
    assert _run(f"end-unread-{os.getpid()}", keep_sending=False) == FRAMES


def test_the_last_frames_of_a_peer_that_leaves_while_we_send_to_it_arrive():
    for attempt in range(3):
        assert _run(f"end-send-{os.getpid()}-{attempt}", keep_sending=True) == FRAMES
