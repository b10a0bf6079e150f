"""Ctrl-C during a run waits for the next batch boundary; a second Ctrl-C interrupts at once."""

import signal

import pytest

from ddt_lightning.interrupt import InterruptBetweenBatches


@pytest.fixture
def default_sigint():
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, previous)


def test_ctrl_c_is_raised_at_the_next_batch_boundary_and_the_handler_is_given_back(default_sigint):
    callback = InterruptBetweenBatches()
    callback.setup(None, None, "fit")
    signal.raise_signal(signal.SIGINT)  # lands "inside a store write": nothing is raised here
    assert callback.interrupt.pending
    with pytest.raises(KeyboardInterrupt):
        callback.on_train_batch_start(None, None, None, 0)
    callback.on_train_batch_end(None, None, None, None, 0)  # raised once only
    callback.teardown(None, None, "fit")
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler


def test_a_second_ctrl_c_interrupts_at_once(default_sigint):
    callback = InterruptBetweenBatches()
    callback.setup(None, None, "fit")
    signal.raise_signal(signal.SIGINT)
    with pytest.raises(KeyboardInterrupt):
        signal.raise_signal(signal.SIGINT)
    callback.on_exception(None, None, KeyboardInterrupt())
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler


def test_a_ctrl_c_after_the_last_batch_interrupts_at_teardown(default_sigint):
    callback = InterruptBetweenBatches()
    callback.setup(None, None, "fit")
    signal.raise_signal(signal.SIGINT)
    with pytest.raises(KeyboardInterrupt):
        callback.teardown(None, None, "fit")
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler


def test_a_handler_of_the_users_own_is_kept(default_sigint):
    def own_handler(signum, frame):
        pass

    signal.signal(signal.SIGINT, own_handler)
    callback = InterruptBetweenBatches()
    callback.setup(None, None, "fit")
    signal.raise_signal(signal.SIGINT)
    assert not callback.interrupt.pending
    callback.teardown(None, None, "fit")
    assert signal.getsignal(signal.SIGINT) is own_handler
