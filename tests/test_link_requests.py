"""The COMMAND_LONG queue on its own: sends, retries, IN_PROGRESS, TEMPORARILY_REJECTED, give-up."""

from __future__ import annotations

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from offboard.link import convert
from offboard.link.events import Step
from offboard.link.requests import Completed, RequestQueue, Send

ARM = convert.arm_disarm(True)
MODE = convert.set_mode((1.0, 6.0, 0.0), "switch to OFFBOARD")


def queue(attempts: int = 3) -> RequestQueue:
    return RequestQueue(ack_timeout_s=0.5, ack_attempts=attempts, in_progress_timeout_s=5.0)


def test_sends_at_once_and_completes_on_accept():
    q = queue()
    assert q.idle and q.poll(0.0) is None
    q.add(Step.ARM, ARM)
    assert not q.idle
    sent = q.poll(0.0)
    assert sent == Send(Step.ARM, ARM, 1) and sent.confirmation == 0
    assert q.poll(0.1) is None  # waiting for the ACK
    assert q.expects(ARM.command) and not q.expects(MODE.command)
    done = q.ack(ARM.command, mavlink.MAV_RESULT_ACCEPTED, 0.2)
    assert done == Completed(Step.ARM, ARM, mavlink.MAV_RESULT_ACCEPTED)
    assert q.idle


def test_one_at_a_time_in_order():
    q = queue()
    q.add(Step.ARM, ARM)
    q.add(Step.OFFBOARD, MODE)
    assert q.poll(0.0) == Send(Step.ARM, ARM, 1)
    assert q.ack(MODE.command, mavlink.MAV_RESULT_ACCEPTED, 0.1) is None  # not the one in flight
    assert q.ack(ARM.command, mavlink.MAV_RESULT_DENIED, 0.1) == Completed(
        Step.ARM, ARM, mavlink.MAV_RESULT_DENIED
    )
    assert q.poll(0.1) == Send(Step.OFFBOARD, MODE, 1)


def test_retries_after_ack_timeout_then_gives_up():
    q = queue(attempts=3)
    q.add(Step.OFFBOARD, MODE)
    assert q.poll(0.0) == Send(Step.OFFBOARD, MODE, 1)
    assert q.poll(0.49) is None
    assert q.poll(0.5) == Send(Step.OFFBOARD, MODE, 2)
    assert q.poll(1.0) == Send(Step.OFFBOARD, MODE, 3)
    assert q.poll(1.4) is None
    assert q.poll(1.5) == Completed(Step.OFFBOARD, MODE, None)
    assert q.idle


def test_in_progress_extends_the_wait():
    q = queue()
    q.add(Step.ARM, ARM)
    q.poll(0.0)
    assert q.ack(ARM.command, mavlink.MAV_RESULT_IN_PROGRESS, 0.1) is None
    assert q.poll(4.0) is None  # 0.1 + 5 s
    assert q.poll(5.1) == Send(Step.ARM, ARM, 2)


def test_temporarily_rejected_is_retried_until_the_last_attempt():
    q = queue(attempts=2)
    q.add(Step.OFFBOARD, MODE)
    q.poll(0.0)
    rejected = mavlink.MAV_RESULT_TEMPORARILY_REJECTED
    assert q.ack(MODE.command, rejected, 0.1) is None
    assert q.poll(0.5) is None
    assert q.poll(0.6) == Send(Step.OFFBOARD, MODE, 2)
    assert q.ack(MODE.command, rejected, 0.7) == Completed(Step.OFFBOARD, MODE, rejected)


def test_clear_forgets_everything_without_completions():
    q = queue()
    q.add(Step.ARM, ARM)
    q.add(Step.OFFBOARD, MODE)
    q.poll(0.0)
    q.clear()
    assert q.idle and q.poll(10.0) is None
    assert q.ack(ARM.command, mavlink.MAV_RESULT_ACCEPTED, 10.0) is None
