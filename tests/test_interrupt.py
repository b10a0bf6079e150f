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


@pytest.mark.parametrize("command", ["policy", "online"])
@pytest.mark.parametrize(("stop", "status"), [(signal.SIGINT, "KILLED"), (None, "FAILED")], ids=["ctrl-c", "error"])
def test_a_parent_run_stopped_while_its_settings_are_logged_is_not_left_running(default_sigint, tmp_path, monkeypatch,
                                                                                command, stop, status):
    from mlflow.tracking import MlflowClient

    import ddt_lightning.online.runs as online_runs
    import ddt_lightning.policy.runs as policy_runs

    uri = f"sqlite:///{tmp_path}/mlflow.db"
    real_log_text = MlflowClient.log_text

    def log_text(self, run_id, text, artifact_file):
        if stop is None:
            raise OSError("disk full")
        signal.raise_signal(stop)  # Ctrl-C in the middle of the parent's first writes
        return real_log_text(self, run_id, text, artifact_file)

    monkeypatch.setattr(MlflowClient, "log_text", log_text)
    create_parent = {"policy": lambda: policy_runs.create_parent(uri, "e", {"a": 1}, {}, {"p": 1}, "config"),
                     "online": lambda: online_runs.create_parent(uri, "e", {"a": 1}, {"p": 1}, "config")}[command]
    with pytest.raises(KeyboardInterrupt if stop else OSError):
        create_parent()
    client = MlflowClient(uri)
    (run,) = client.search_runs([client.get_experiment_by_name("e").experiment_id])
    assert run.info.status == status
    if stop:  # the write under way when Ctrl-C came was finished first, and so were the rest
        assert run.data.params == {"p": "1"}
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
