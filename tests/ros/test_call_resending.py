"""The scheduler's waits on idempotent requests: a lost request is sent again, the first answer wins,
the others are forgotten, and the wait ends with the message a goal aborts with. No DDS: the
requests are rclpy futures completed by the test."""
from __future__ import annotations

import threading

import pytest

pytestmark = pytest.mark.ros


def _sender(answer_on: int, answer: str = 'answer'):
    """A send() whose `answer_on`-th request (1-based) is answered at once; the others are lost."""
    from rclpy.task import Future

    sent: list = []

    def send():
        future = Future()
        sent.append(future)
        if len(sent) == answer_on:
            future.set_result(answer)
        return future
    return send, sent


def test_a_lost_request_is_sent_again_and_the_others_are_forgotten():
    from dual_arm_scheduler.ros.scheduler import call_resending

    send, sent = _sender(answer_on=3)
    forgotten = []
    assert call_resending(send, 5.0, 'the server', 0.05, forget=forgotten.append) == 'answer'
    assert len(sent) == 3
    assert forgotten == sent[:2]


def test_an_answer_to_an_earlier_request_ends_the_wait():
    from dual_arm_scheduler.ros.scheduler import call_resending

    send, sent = _sender(answer_on=0)   # none answered at once
    threading.Timer(0.3, lambda: sent[0].set_result('late')).start()
    assert call_resending(send, 5.0, 'the server', 0.1) == 'late'
    assert len(sent) >= 2


def test_no_answer_is_refused_with_what_did_not_answer():
    from dual_arm_scheduler.ros.scheduler import GoalRejected, call_resending

    send, sent = _sender(answer_on=0)
    with pytest.raises(GoalRejected, match=r'^the server did not answer within 0\.3 s$'):
        call_resending(send, 0.3, 'the server', 0.1)
    assert 3 <= len(sent) <= 5


def test_a_server_gone_from_the_graph_is_lost_and_a_stop_request_ends_the_wait():
    from dual_arm_scheduler.ros.scheduler import SERVER_LOST_S, ServerLost, StopRequested, call_resending

    send, _ = _sender(answer_on=0)
    with pytest.raises(ServerLost, match='went away'):
        call_resending(send, SERVER_LOST_S + 5.0, 'the server', 0.1, server_ready=lambda: False)
    with pytest.raises(StopRequested):
        call_resending(send, 5.0, 'the server', 0.1, should_stop=lambda: True)


def test_wait_future_never_sends_again():
    from rclpy.task import Future

    from dual_arm_scheduler.ros.scheduler import GoalRejected, wait_future

    future = Future()
    with pytest.raises(GoalRejected, match='did not answer within 0.2 s'):
        wait_future(future, 0.2, 'the server')
    future.set_result(7)
    assert wait_future(future, 0.2, 'the server') == 7
