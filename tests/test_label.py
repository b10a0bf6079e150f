"""The labelling page's store, API and export, through the page's own HTTP API (Flask's test client): several
labellers' soft labels, every bad request refused with the store unchanged, the token, a 100-pair round trip
against the synthetic labeller, and a paused online round that goes on once a person has answered."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml

from conftest import REPO, tiny_data_settings
from ddt_lightning.checks import ConfigError
from ddt_lightning.data.npz import load_preferences_npz
from ddt_lightning.label.command import build_parser, finished_page, main, prepare_store
from ddt_lightning.label.export import export_store, write_labels
from ddt_lightning.label.render import Domain, domain_of
from ddt_lightning.label.server import FinishedPage, create_app
from ddt_lightning.label.store import MAX_NAME_LENGTH, LabelStore
from ddt_lightning.online.labellers import SyntheticLabeller
from ddt_lightning.online.queries import Queries

ANSWER_OF_LABEL = {1.0: "left", 0.0: "right", 0.5: "equal"}


def tiny_fit_config(folder: Path, **changes: object) -> Path:
    """A fit config whose data section is the tiny CartPole (12 rollouts of 30 steps, 5-step snippets)."""
    data = tiny_data_settings(cache_dir=folder / "cache", **changes)
    data.pop("batch_size")
    path = folder / "fit.yaml"
    path.write_text(yaml.safe_dump({"data": {"class_path": "ddt_lightning.data.GymPreferenceDataModule",
                                             "init_args": data}}))
    return path


def filled_store(folder: Path, pairs: int = 20) -> LabelStore:
    """A store of ``pairs`` pairs drawn by the command from the tiny CartPole's trajectories."""
    args = build_parser().parse_args(["--config", str(tiny_fit_config(folder)), "--store",
                                      str(folder / "labels.sqlite"), "--pairs", str(pairs)])
    return prepare_store(args)[0]


def client_of(store: LabelStore, token: str | None = None):
    data = json.loads(store.meta("data_config"))
    return create_app(store, domain_of(data, store.pool.state_shape), FinishedPage("done"), token).test_client()


def queries_of(sides: list) -> Queries:
    """Queries of stored pairs' ``sides``, each ``((trajectory, start, length), (trajectory, start, length))``."""
    return Queries(*(torch.tensor([[side0[k], side1[k]] for side0, side1 in sides]) for k in range(3)))


def snapshot(store: LabelStore) -> list:
    return store.answers()


def test_the_command_draws_pairs_of_the_snippet_length_and_a_restart_keeps_them(tmp_path, capsys):
    store = filled_store(tmp_path)
    pairs = store.pairs()
    assert len(pairs) == 20 and all(side[2] == 5 for pair in pairs for side in pair.sides)
    # Run again on the same store: the pairs stay as they are; an export of no answers is one line.
    assert main(["--config", str(tiny_fit_config(tmp_path)), "--store", str(store.path), "--pairs", "20",
                 "--export", str(tmp_path / "none.npz")]) == 2
    assert [p.sides for p in LabelStore(store.path).pairs()] == [p.sides for p in pairs]
    captured = capsys.readouterr()
    assert "holds 20 pairs already" in captured.out
    assert captured.err == "error: the labelled pairs must be at least 3 (one each for train, val and test) but got 0.\n"


def test_an_export_splits_with_the_stores_seed_unless_one_is_given(tmp_path, capsys):
    from ddt_lightning.data.splits import split_trajectories

    config = str(tiny_fit_config(tmp_path))
    store_path = str(tmp_path / "labels.sqlite")
    assert main(["--config", config, "--store", store_path, "--pairs", "20", "--seed", "3",
                 "--export", str(tmp_path / "none.npz")]) == 2  # made, and nothing answered yet
    store = LabelStore(store_path)
    fractions = float(store.meta("val_fraction")), float(store.meta("test_fraction"))  # the config's
    client = client_of(store)
    for pair in range(1, 21):
        client.post("/api/answer", json={"pair": pair, "labeller": "ann", "answer": "left"})
    # Served again with its config, without --seed and then with another: the store keeps the seed it was made with.
    assert main(["--config", config, "--store", store_path, "--pairs", "20", "--export",
                 str(tmp_path / "made.npz")]) == 0
    assert main(["--config", config, "--store", store_path, "--pairs", "20", "--seed", "7", "--export",
                 str(tmp_path / "seven.npz")]) == 0
    assert main(["--store", store_path, "--export", str(tmp_path / "given.npz"), "--seed", "5"]) == 0
    assert main(["--store", store_path, "--export", str(tmp_path / "again.npz")]) == 0
    for name, seed in (("made", 3), ("seven", 7), ("given", 5), ("again", 3)):
        split = load_preferences_npz(tmp_path / f"{name}.npz")[2]
        assert torch.equal(split, split_trajectories(20, *fractions, seed).repeat_interleave(2)), name
    splits = [split_trajectories(20, *fractions, seed) for seed in (0, 3, 5, 7)]
    assert all(not torch.equal(a, b) for i, a in enumerate(splits) for b in splits[i + 1:])  # each seed tells


def test_each_labeller_goes_on_at_their_own_first_unanswered_pair_and_skips_are_not_shown_again(tmp_path):
    store = filled_store(tmp_path)
    client = client_of(store)
    first = client.get("/api/state?labeller=ann").get_json()
    assert (first["pair"]["id"], first["answered"], first["total"]) == (1, 0, 20)
    assert client.post("/api/answer", json={"pair": 1, "labeller": "ann", "answer": "left"}).status_code == 200
    after_skip = client.post("/api/answer", json={"pair": 2, "labeller": "ann", "answer": "skip"}).get_json()
    assert after_skip["pair"]["id"] == 3 and after_skip["answered"] == 2
    assert client.get("/api/state?labeller=bob").get_json()["pair"]["id"] == 1
    # Undo takes back ann's latest answer (the skip); an edit changes an earlier one.
    assert client.post("/api/undo", json={"labeller": "ann"}).get_json()["pair"]["id"] == 2
    # Nothing left to undo for a labeller without answers: a 409 the page shows, not a silent 200.
    nothing = client.post("/api/undo", json={"labeller": "zed"})
    assert (nothing.status_code, nothing.get_json()["error"]) == (
        409, "labeller must be one with an answer to take back but got 'zed'.")
    assert client.post("/api/edit", json={"pair": 1, "labeller": "ann", "answer": "right"}).status_code == 200
    assert store.answers("ann") == [(1, "ann", "right", 0.0)]


def test_two_answers_to_one_pair_at_once_are_one_answer_and_one_409(tmp_path, monkeypatch):
    import ddt_lightning.label.store as store_module
    from ddt_lightning.label.store import AnswerError

    store = filled_store(tmp_path, pairs=2)
    real_time = store_module.time.time

    def slow_time():  # widens the gap between the check for an earlier answer and the write
        time.sleep(0.3)
        return real_time()

    monkeypatch.setattr(store_module.time, "time", slow_time)
    statuses = []

    def answer(side):
        try:
            store.answer(1, "ann", side)
            statuses.append(200)
        except AnswerError as error:
            statuses.append(error.status)

    threads = [threading.Thread(target=answer, args=(side,)) for side in ("left", "right")]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    assert sorted(statuses) == [200, 409] and len(store.answers("ann")) == 1


def test_two_labellers_answers_average_into_soft_labels_and_their_agreement_is_reported(tmp_path):
    store = filled_store(tmp_path)
    client = client_of(store)
    ann = ["left", "left", "equal", "right", "skip", "left"]
    bob = ["left", "right", "left", "right", "right", "skip"]
    for pair, (a, b) in enumerate(zip(ann, bob), start=1):
        client.post("/api/answer", json={"pair": pair, "labeller": "ann", "answer": a})
        client.post("/api/answer", json={"pair": pair, "labeller": "bob", "answer": b})
    written, agreement = export_store(store, tmp_path / "labels.npz")
    # Means by hand: (1+1)/2, (1+0)/2, (0.5+1)/2, (0+0)/2, bob's 0 alone, ann's 1 alone.
    expected = [1.0, 0.5, 0.75, 0.0, 0.0, 1.0]
    trajectories, pairs, split = load_preferences_npz(tmp_path / "labels.npz")
    assert written == 6 and sorted(pairs.labels.tolist()) == sorted(expected)
    # Pairs 1 to 4 have two answers each; 1 and 4 agree.
    assert (agreement.pairs_with_several, agreement.unanimous_share, agreement.pairwise_share) == (4, 0.5, 0.5)
    # Each side is its own trajectory, and its states are the pool's snippet.
    pool = store.pool
    for i, stored in enumerate(store.pairs()[:6]):
        for side in range(2):
            t, s, n = stored.sides[side]
            assert torch.equal(trajectories.states[trajectories.state_index[pairs.trajectory[i, side], :n]],
                               pool.states[pool.state_index[t, s:s + n]])
    assert pairs.labels.tolist() == expected
    assert set(split.tolist()) == {0, 1, 2} and torch.equal(split[0::2], split[1::2])


@pytest.mark.parametrize(("method", "path", "payload", "status", "message"), [
    ("post", "/api/answer", {"pair": 999, "labeller": "ann", "answer": "left"}, 404, "pair must be the id of a pair"),
    ("post", "/api/answer", {"pair": 1, "labeller": "ann", "answer": "left"}, 409, "has not answered"),
    ("post", "/api/answer", {"pair": 1, "labeller": "ann", "answer": "better"}, 400, "answer must be one of"),
    ("post", "/api/answer", {"pair": "one", "labeller": "ann", "answer": "left"}, 400, "pair must be an integer"),
    ("post", "/api/answer", "not json", 400, "request must be a JSON object"),
    ("post", "/api/answer", {"pair": 2, "labeller": "x" * (MAX_NAME_LENGTH + 1), "answer": "left"}, 400,
     f"labeller must be at most {MAX_NAME_LENGTH} characters"),
    ("post", "/api/edit", {"pair": 3, "labeller": "ann", "answer": "left"}, 409, "has answered, to edit"),
    ("get", "/api/state?labeller=", None, 400, "labeller must be a non-empty name"),
    ("get", "/media/1/7", None, 404, "media must be side 0 or 1"),
    ("get", "/nowhere", None, 404, "path must be one of the page's"),
])
def test_every_bad_request_gets_its_4xx_in_one_line_and_leaves_the_store_unchanged(tmp_path, method, path,
                                                                                      payload, status, message):
    store = filled_store(tmp_path)
    client = client_of(store)
    client.post("/api/answer", json={"pair": 1, "labeller": "ann", "answer": "left"})
    before = snapshot(store)
    if method == "get":
        response = client.get(path)
    elif isinstance(payload, str):
        response = client.post(path, data=payload, content_type="application/json")
    else:
        response = client.post(path, json=payload)
    assert response.status_code == status
    error = response.get_json()["error"]
    assert message in error and "\n" not in error and error.endswith(".")
    assert snapshot(store) == before


def test_with_a_token_every_request_must_carry_it(tmp_path):
    store = filled_store(tmp_path)
    client = client_of(store, token="s3cret")
    assert client.get("/").status_code == 401
    assert client.get("/api/state?labeller=ann").status_code == 401
    assert client.post("/api/answer", json={"pair": 1, "labeller": "ann", "answer": "left"},
                       headers={"X-Token": "wrong"}).status_code == 401
    assert store.answers() == []
    assert client.get("/?token=s3cret").status_code == 200
    assert client.post("/api/answer", json={"pair": 1, "labeller": "ann", "answer": "left"},
                       headers={"X-Token": "s3cret"}).status_code == 200


def test_binding_elsewhere_than_localhost_needs_a_token(tmp_path, capsys):
    assert main(["--store", str(tmp_path / "s.sqlite"), "--host", "0.0.0.0"]) == 2
    assert capsys.readouterr().err.strip() == (
        "error: --token must be given when --host is not 127.0.0.1 (every request must then carry it) but got None.")


def test_a_port_another_program_holds_is_one_line(tmp_path, capsys):
    import socket

    store = filled_store(tmp_path)
    with socket.socket() as other:
        other.bind(("127.0.0.1", 0))
        other.listen()
        port = other.getsockname()[1]
        assert main(["--store", str(store.path), "--port", str(port)]) == 2
    assert capsys.readouterr().err == (
        f"error: --port must be a free port on 127.0.0.1 (0: any free one) but got {port} (Address already in use).\n")


@pytest.mark.parametrize("export", [True, False])
def test_a_store_that_is_not_sqlite_is_one_line_and_left_as_it_was(tmp_path, capsys, export):
    path = tmp_path / "notes.txt"
    path.write_text("not a database\n")
    assert main(["--store", str(path)] + (["--export", str(tmp_path / "x.npz")] if export else [])) == 2
    assert capsys.readouterr().err == (
        f"error: --store must be a label store (SQLite) but got {str(path)!r} (file is not a database).\n")
    assert path.read_text() == "not a database\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["notes.txt"]


def test_another_programs_sqlite_database_is_refused_and_gets_no_tables(tmp_path, capsys):
    import sqlite3

    path = tmp_path / "mlflow.db"
    names = ["experiments", "metrics", "params", "runs", "tags", "traces", "z_more"]
    with sqlite3.connect(path) as connection:
        connection.executescript("".join(f"CREATE TABLE {name} (id TEXT);" for name in names))
    before = path.read_bytes()
    assert main(["--store", str(path)]) == 2
    assert capsys.readouterr().err == (f"error: --store must be a label store (SQLite) but got {str(path)!r} (a "
                                       "database of other tables, experiments, metrics, params, runs, tags and 2 "
                                       "more).\n")
    assert path.read_bytes() == before  # neither the store's tables nor its journal mode (WAL) were written
    assert sorted(p.name for p in tmp_path.iterdir()) == ["mlflow.db"]


def test_programs_opening_a_new_store_at_once_each_find_all_its_tables_in_wal_mode(tmp_path):
    import sqlite3

    # The online loop creates the store while the page (or a poll) opens it: none may see half of its tables. Before
    # creation was one transaction, about half of these rounds of four openers failed.
    for attempt in range(25):
        path = tmp_path / f"store{attempt}.sqlite"
        start, errors = threading.Barrier(4), []

        def open_store() -> None:
            start.wait()
            try:
                LabelStore(path)
            except sqlite3.Error as error:
                errors.append(repr(error))

        openers = [threading.Thread(target=open_store) for _ in range(4)]
        for opener in openers:
            opener.start()
        for opener in openers:
            opener.join()
        assert errors == []
        with sqlite3.connect(path) as connection:
            assert connection.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
            assert {row[0] for row in connection.execute("SELECT name FROM sqlite_master")} >= {
                "meta", "pairs", "answers"}


def test_opening_a_store_while_another_program_writes_to_it_does_not_wait(tmp_path):
    import sqlite3

    path = tmp_path / "store.sqlite"
    LabelStore(path)
    writer = sqlite3.connect(path, isolation_level=None)
    writer.execute("BEGIN IMMEDIATE")  # the online loop adding a batch of pairs, say
    try:
        started = time.monotonic()
        assert LabelStore(path).pairs() == []  # WAL: read beside the writer, with no write of its own
        assert time.monotonic() - started < 5  # a write would wait out the 30 s busy timeout
    finally:
        writer.execute("ROLLBACK")
        writer.close()


def test_another_programs_database_is_refused_at_once_while_that_program_writes(tmp_path, capsys):
    import sqlite3

    path = tmp_path / "mlflow.db"
    writer = sqlite3.connect(path, isolation_level=None)
    writer.execute("CREATE TABLE runs (id TEXT)")
    writer.execute("BEGIN IMMEDIATE")  # MLflow logging a metric, say
    try:
        started = time.monotonic()
        assert main(["--store", str(path)]) == 2
        assert time.monotonic() - started < 5  # not after the 30 s busy timeout, as "database is locked"
    finally:
        writer.execute("ROLLBACK")
        writer.close()
    assert capsys.readouterr().err == (f"error: --store must be a label store (SQLite) but got {str(path)!r} (a "
                                       "database of other tables, runs).\n")


def test_a_store_whose_creation_was_cut_short_is_completed(tmp_path):
    import sqlite3

    path = tmp_path / "store.sqlite"
    with sqlite3.connect(path) as connection:
        connection.execute("CREATE TABLE meta (key TEXT PRIMARY KEY, value BLOB NOT NULL)")
    LabelStore(path).set_meta("k", "v")
    with sqlite3.connect(path) as connection:
        assert {row[0] for row in connection.execute("SELECT name FROM sqlite_master WHERE type = 'table'")} == {
            "meta", "pairs", "answers"}


def test_an_online_config_whose_store_is_not_sqlite_is_one_line_before_any_round(tmp_path, capsys):
    from test_online import tiny_online_config

    from ddt_lightning.online.command import main as online_main

    notes = tmp_path / "notes.txt"
    notes.write_text("not a database\n")
    config = tiny_online_config(tmp_path, labeller={"class_path": "ddt_lightning.label.StoreLabeller",
                                                    "init_args": {"store": str(notes)}})
    assert online_main(["--config", str(config)]) == 2
    assert capsys.readouterr().err == (f"error: store must be a label store (SQLite) but got {str(notes)!r} (file is "
                                       "not a database).\n")
    assert not (tmp_path / "mlflow.db").exists()  # refused before the parent run is created
    assert not (tmp_path / "online").exists()  # and before the out dir is made


def test_a_waiting_store_labeller_stops_at_the_loops_interrupt_check(tmp_path):
    from ddt_lightning.label import StoreLabeller

    store = filled_store(tmp_path, pairs=4)
    pairs = store.pairs()
    queries = queries_of([p.sides for p in pairs])
    labeller = StoreLabeller(str(store.path), poll_seconds=0.01)
    checks = []

    def ctrl_c_on_the_third_look():
        checks.append(len(checks))
        if len(checks) == 3:
            raise KeyboardInterrupt

    labeller.check_interrupt = ctrl_c_on_the_third_look  # what the loop sets to its deferred Ctrl-C
    with pytest.raises(KeyboardInterrupt):
        labeller.label(store.pool, queries)  # nobody answers: it waits, looking at each poll
    assert checks == [0, 1, 2] and store.answers() == []


def test_an_export_path_that_is_not_npz_is_refused(tmp_path, capsys):
    assert main(["--store", str(tmp_path / "s.sqlite"), "--export", str(tmp_path / "labels.csv")]) == 2
    assert capsys.readouterr().err == ("error: --export must be a path ending in .npz (the preference file fit reads) "
                                       f"but got {str(tmp_path / 'labels.csv')!r}.\n")
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(("class_path", "reason"), [
    ("not_installed_anywhere.GymData", "no module named 'not_installed_anywhere'"),
    ("ddt_lightning.data.GymPrefDataModule", "module ddt_lightning.data has no GymPrefDataModule")])
def test_a_data_class_that_cannot_be_found_is_one_line_and_makes_no_store(tmp_path, capsys, class_path, reason):
    config = tiny_fit_config(tmp_path)
    loaded = yaml.safe_load(config.read_text())
    loaded["data"]["class_path"] = class_path
    config.write_text(yaml.safe_dump(loaded))
    store = tmp_path / "labels" / "new.sqlite"
    assert main(["--config", str(config), "--store", str(store), "--pairs", "3"]) == 2
    assert capsys.readouterr().err == (f"error: --config's data.class_path must be a PreferenceDataModule subclass in "
                                       f"an imported module but got {class_path!r} ({reason}).\n")
    assert not (tmp_path / "labels").exists()  # neither the store nor its folder


def test_a_folder_given_as_a_new_store_is_refused_before_any_data_is_built(tmp_path, capsys, monkeypatch):
    import ddt_lightning.label.command as label_command

    monkeypatch.setattr(label_command, "pair_source", lambda config: pytest.fail("the data module was built"))
    (tmp_path / "folder").mkdir()
    assert main(["--config", str(tiny_fit_config(tmp_path)), "--store", str(tmp_path / "folder"), "--pairs", "3"]) == 2
    assert capsys.readouterr().err.startswith(f"error: --store must be a label store (SQLite) but got "
                                              f"{str(tmp_path / 'folder')!r} (")


def test_exporting_a_missing_store_is_refused_without_creating_it(tmp_path, capsys):
    path = tmp_path / "labels" / "missing.sqlite"
    assert main(["--store", str(path), "--export", str(tmp_path / "out.npz")]) == 2
    assert list(tmp_path.iterdir()) == []  # neither the store nor its folder
    assert capsys.readouterr().err == f"error: --store must be an existing store to export but got {str(path)!r}.\n"


def test_100_pairs_answered_through_the_api_export_exactly_what_the_synthetic_labeller_writes(tmp_path):
    store = filled_store(tmp_path, pairs=100)
    client = client_of(store)
    pairs = store.pairs()
    queries = queries_of([p.sides for p in pairs])
    synthetic = SyntheticLabeller().label(store.pool, queries).tolist()
    state = client.get("/api/state?labeller=script").get_json()
    while state["pair"] is not None:
        label = synthetic[state["pair"]["id"] - 1]
        state = client.post("/api/answer", json={"pair": state["pair"]["id"], "labeller": "script",
                                                 "answer": ANSWER_OF_LABEL[label]}).get_json()
    assert state["answered"] == 100
    export_store(store, tmp_path / "page.npz")
    write_labels(tmp_path / "synthetic.npz", store.pool, pairs, synthetic, 0.25, 0.25, 0)
    with np.load(tmp_path / "page.npz") as page, np.load(tmp_path / "synthetic.npz") as reference:
        assert sorted(page.files) == sorted(reference.files)
        for key in page.files:
            assert np.array_equal(page[key], reference[key]), key
        assert page["labels"].tolist() == synthetic
        # By hand: each pair's sides are trajectories 2i and 2i + 1, in one split, 50/25/25 for fractions 0.25/0.25.
        assert page["pairs"].tolist() == [[2 * i, 2 * i + 1] for i in range(100)]
        split = page["split"]
        assert (split[0::2] == split[1::2]).all() and np.bincount(split[0::2]).tolist() == [50, 25, 25]


def test_an_online_run_whose_store_is_missing_is_one_line_and_makes_no_file(tmp_path):
    from mlflow.tracking import MlflowClient

    from ddt_lightning.online.runs import SETTINGS_ARTIFACT

    uri = f"sqlite:///{tmp_path}/mlflow.db"
    client = MlflowClient(uri)
    run_id = client.create_run(client.create_experiment("online-test")).info.run_id
    missing = tmp_path / "labels" / "online.sqlite"
    client.log_dict(run_id, {"labeller": {"class_path": "ddt_lightning.label.StoreLabeller",
                                          "init_args": {"store": str(missing)}},
                             "data": {"class_path": "ddt_lightning.data.GymPreferenceDataModule", "init_args": {}}},
                    SETTINGS_ARTIFACT)
    with pytest.raises(ConfigError, match=rf"^--store must be the label store of online run {run_id}, which its first "
                                          rf"round writes but got '{missing}'\.$"):
        prepare_store(build_parser().parse_args(["--online-run", run_id, "--tracking-uri", uri]))
    assert not missing.parent.exists()


def test_an_online_run_in_a_folder_store_is_one_line(monkeypatch):
    monkeypatch.delenv("MLFLOW_ALLOW_FILE_STORE", raising=False)
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    with pytest.raises(ConfigError, match=r"^tracking_uri must be a database or server store such as "
                                          r"sqlite:///mlruns/mlflow\.db \(MLflow refuses a folder\) but got '/nope/x'\.$"):
        prepare_store(build_parser().parse_args(["--online-run", "0123abcd", "--tracking-uri", "/nope/x"]))


def test_the_finished_page_of_a_store_says_how_to_fit_and_of_an_online_run_asks_again():
    own = finished_page("labels/cartpole.sqlite", "configs/cartpole.yaml", None)
    assert own.commands == ("ddt-lightning label --store labels/cartpole.sqlite --export labels/cartpole.npz\n"
                            "ddt-lightning fit --config configs/cartpole.yaml --data "
                            "ddt_lightning.data.NpzPreferenceDataModule --data.path labels/cartpole.npz")
    assert own.poll_seconds is None
    # An online run's store names no fit config (an online config is not one): the placeholder says so.
    assert "--config <your fit config> " in finished_page("labels/online.sqlite", "", None).commands
    online = finished_page("labels/online.sqlite", "", "0123abcd")
    assert (online.commands, online.poll_seconds) == ("", 5.0)
    assert "0123abcd goes on by itself" in online.text


def test_a_finished_page_shows_its_text_and_a_new_round_s_pairs_once_added(tmp_path):
    store = filled_store(tmp_path, pairs=3)
    data = json.loads(store.meta("data_config"))
    finished = finished_page(str(store.path), "", "0123abcd")
    client = create_app(store, domain_of(data, store.pool.state_shape), finished).test_client()
    state = client.get("/api/state?labeller=ann").get_json()
    while state["pair"] is not None:
        state = client.post("/api/answer", json={"pair": state["pair"]["id"], "labeller": "ann",
                                                 "answer": "left"}).get_json()
    assert state["finished"] == {"text": finished.text, "commands": "", "poll_seconds": 5.0}
    # The next round adds its pairs to the served store: the page's next poll gets the first of them.
    length = store.pairs()[0].sides[0][2]
    added = store.add_pairs(store.pool, torch.tensor([[0, 1]]), torch.tensor([[0, 0]]), torch.tensor([[length] * 2]))
    state = client.get("/api/state?labeller=ann").get_json()
    assert (state["pair"]["id"], state["answered"], state["total"]) == (added[0], 3, 4)


def test_a_store_refuses_another_runs_trajectories_and_takes_its_own_grown_pool(tmp_path):
    from ddt_lightning.data.trajectories import TrajectorySet
    from ddt_lightning.label import StoreLabeller

    def pool(first_value: float, count: int) -> TrajectorySet:
        return TrajectorySet.from_padded(first_value + torch.arange(count * 10 * 2.0).reshape(count, 10, 2))

    store = LabelStore(tmp_path / "shared.sqlite")
    sides = torch.tensor([[0, 1]]), torch.tensor([[0, 0]]), torch.tensor([[3, 3]])
    (first,) = store.add_pairs(pool(0.0, 4), *sides)
    store.answer(first, "ann", "left")
    assert store.add_pairs(pool(0.0, 6), *sides) == [first + 1]  # the same run's pool, grown
    message = (f"store must be a store of this run's trajectories (it holds another run's pairs: give each run its own "
               f"store) but got '{tmp_path / 'shared.sqlite'}'.")
    with pytest.raises(ConfigError) as refused:
        store.add_pairs(pool(1000.0, 4), *sides)  # another run's: answers would be read against these states
    assert str(refused.value) == message
    labeller = StoreLabeller(str(tmp_path / "shared.sqlite"))
    with pytest.raises(ConfigError) as refused:  # before it matches the first pair's (0, 0) against the old answer
        labeller.label(pool(1000.0, 4), Queries(*sides))
    assert str(refused.value) == message
    assert LabelStore(tmp_path / "shared.sqlite").pool.states[0].tolist() == [0.0, 1.0]


def test_a_paused_online_round_waits_for_the_page_and_goes_on_once_answered(tmp_path, capsys, monkeypatch):
    from test_online import tiny_online_config

    from ddt_lightning.online.command import main as online_main

    store_path = tmp_path / "online.sqlite"
    config = tiny_online_config(tmp_path, rounds=1, policy={"timesteps": 0}, labeller={
        "class_path": "ddt_lightning.label.StoreLabeller", "init_args": {"store": str(store_path),
                                                                         "poll_seconds": 0.1}})
    status: list[int] = []
    loop = threading.Thread(target=lambda: status.append(online_main(["--config", str(config)])))
    loop.start()
    deadline = time.monotonic() + 60
    while not (store_path.is_file() and LabelStore(store_path).pairs()) and time.monotonic() < deadline:
        time.sleep(0.1)
    store = LabelStore(store_path)
    assert len(store.pairs()) == 10
    time.sleep(0.5)
    assert loop.is_alive() and not status  # the round waits for the person
    # `label --online-run <parent>` finds the store the waiting round writes to, and what its data are.
    from mlflow.tracking import MlflowClient

    uri = f"sqlite:///{tmp_path}/mlflow.db"
    experiment = MlflowClient(uri).get_experiment_by_name("online-test")
    (parent,) = [run for run in MlflowClient(uri).search_runs([experiment.experiment_id])
                 if run.data.tags.get("ddt_online.role") == "parent"]
    # The call printed the command that serves its rounds; that command finds the store the round writes to.
    hint = capsys.readouterr().out.splitlines()[0]
    assert hint == (f"each round waits for answers in {store_path}; to give them, run: ddt-lightning label "
                    f"--online-run {parent.info.run_id} --tracking-uri {uri}")
    import mlflow.artifacts

    load_dict, bars = mlflow.artifacts.load_dict, []
    monkeypatch.delenv("MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR", raising=False)
    monkeypatch.setattr(mlflow.artifacts, "load_dict", lambda uri: bars.append(
        os.environ.get("MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR")) or load_dict(uri))
    served, _ = prepare_store(build_parser().parse_args(hint.split("ddt-lightning label ")[1].split()))
    assert served.path == store_path
    assert bars == ["false"]  # the settings are read back without MLflow's download bar
    assert "MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR" not in os.environ
    assert json.loads(served.meta("data_config"))["init_args"]["num_trajectories"] == 16
    client = client_of(store)
    state = client.get("/api/state?labeller=ann").get_json()
    while state["pair"] is not None:
        state = client.post("/api/answer", json={"pair": state["pair"]["id"], "labeller": "ann",
                                                 "answer": "left"}).get_json()
    loop.join(timeout=120)
    assert status == [0]
    (round_file,) = (tmp_path / "online").glob("*/round_000.npz")
    _, pairs, split = load_preferences_npz(round_file)
    assert pairs.labels[split[pairs.trajectory[:, 0]] == 0].tolist() == [1.0] * 10


def test_domains_cartpole_animates_mnist_strips_and_others_plot_features():
    cartpole = {"class_path": "ddt_lightning.data.GymPreferenceDataModule",
                "init_args": {"env_id": "CartPole-v1", "features": [2, 0]}}
    assert domain_of(cartpole, (2,)) == Domain("cartpole", position_feature=1, angle_feature=0)
    mnist = {"class_path": "ddt_lightning.data.MNISTPreferenceDataModule", "init_args": {}}
    assert domain_of(mnist, (1, 28, 28)).kind == "image"
    pendulum = {"class_path": "ddt_lightning.data.GymPreferenceDataModule", "init_args": {"env_id": "Pendulum-v1"}}
    assert domain_of(pendulum, (3,)).media_type is None


RENDER_THEN_WAIT = """
import time
import numpy as np
from ddt_lightning.label.render import CartPoleRenderer
CartPoleRenderer().frames(np.zeros(1), np.zeros(1))
print("rendered", flush=True)
time.sleep(60)
"""


def test_sigterm_still_stops_the_page_once_it_has_drawn_a_cartpole_animation():
    # The first render initialises SDL, which would take SIGTERM over (and ignore it) unless told not to.
    env = {key: value for key, value in os.environ.items() if key != "SDL_NO_SIGNAL_HANDLERS"}
    process = subprocess.Popen([sys.executable, "-c", RENDER_THEN_WAIT], cwd=REPO, env=env, stdout=subprocess.PIPE,
                               text=True)
    try:
        assert process.stdout.readline() == "rendered\n"
        process.send_signal(signal.SIGTERM)
        assert process.wait(timeout=10) == -signal.SIGTERM
    finally:
        process.kill()
        process.wait()


def test_labellers_are_kept_apart_in_progress_and_undo_and_a_name_is_its_stripped_self(tmp_path):
    store = filled_store(tmp_path, pairs=4)
    client = client_of(store)
    for pair, labeller in ((1, "ann"), (2, "ann"), (1, "bob")):
        assert client.post("/api/answer", json={"pair": pair, "labeller": labeller, "answer": "left"}).status_code \
            == 200
    # Each labeller's progress is their own answers: bob has 1 of 4, ann 2 (also when her name comes with spaces).
    assert client.get("/api/state?labeller=bob").get_json()["answered"] == 1
    assert client.get("/api/state?labeller=%20ann%20").get_json()["answered"] == 2
    assert client.post("/api/answer", json={"pair": 3, "labeller": " ann ", "answer": "right"}).status_code == 200
    assert [pair for pair, *_ in store.answers("ann")] == [1, 2, 3]
    # Ann's undos take back her own answers, latest first; bob's answer to pair 1 stays.
    assert [store.undo("ann") for _ in range(4)] == [3, 2, 1, None]
    assert store.answers("bob") == [(1, "bob", "left", 1.0)]
    # The longest name allowed is MAX_NAME_LENGTH characters; one more is a 400.
    longest = {"pair": 2, "labeller": "x" * MAX_NAME_LENGTH, "answer": "left"}
    assert client.post("/api/answer", json=longest).status_code == 200
    too_long = client.post("/api/answer", json={**longest, "labeller": "x" * (MAX_NAME_LENGTH + 1)})
    assert (too_long.status_code, too_long.get_json()["error"]) == (
        400, f"labeller must be at most {MAX_NAME_LENGTH} characters but got {MAX_NAME_LENGTH + 1}.")


def test_a_rounds_labels_wait_for_every_pair_and_the_page_prefetches_the_pairs_after_the_shown_one(tmp_path):
    store = filled_store(tmp_path, pairs=6)
    store.answer(1, "ann", "left")
    assert store.batch_labels([1, 2]) is None  # pair 2 has no answer yet
    store.answer(2, "bob", "skip")
    store.answer(2, "ann", "equal")
    assert store.batch_labels([1, 2]) == [1.0, 0.5]
    state = client_of(store).get("/api/state?labeller=cat").get_json()
    assert state["pair"]["id"] == 1 and [pair["id"] for pair in state["upcoming"]] == [2, 3, 4]


def test_an_export_splits_by_the_stores_val_and_test_fractions_and_keeps_exactly_3_pairs(tmp_path):
    store = filled_store(tmp_path, pairs=20)
    store.set_meta("val_fraction", "0.1")
    store.set_meta("test_fraction", "0.3")
    for pair in range(1, 21):
        store.answer(pair, "ann", "left")
    assert export_store(store, tmp_path / "all.npz")[0] == 20
    with np.load(tmp_path / "all.npz") as exported:
        assert np.bincount(exported["split"][0::2]).tolist() == [12, 2, 6]  # 20 pairs: 10% val, 30% test
    (tmp_path / "few").mkdir()
    few = filled_store(tmp_path / "few", pairs=3)
    for pair in range(1, 4):
        few.answer(pair, "ann", "right")
    assert export_store(few, tmp_path / "few.npz")[0] == 3  # the fewest a train, a val and a test split take


def test_a_store_labeller_asked_again_adds_nothing_and_one_asking_an_old_pair_beside_a_new_one_adds_both(tmp_path):
    from ddt_lightning.label import StoreLabeller

    store = filled_store(tmp_path, pairs=2)
    pairs = store.pairs()
    for pair in pairs:
        store.answer(pair.id, "ann", "left")
    labeller = StoreLabeller(str(store.path), poll_seconds=0.01)

    def ctrl_c():  # the loop's interrupt check, at the first wait: only pairs nobody answered make it wait
        raise KeyboardInterrupt

    labeller.check_interrupt = ctrl_c
    asked = queries_of([p.sides for p in pairs])
    assert labeller.label(store.pool, asked).tolist() == [1.0, 1.0]
    assert labeller.label(store.pool, asked).tolist() == [1.0, 1.0]  # a resumed round: the same pairs
    assert len(store.pairs()) == 2
    # A new pair beside an old one: both go in as a new batch (asked, not matched), and nothing fails.
    new_side = (pairs[0].sides[1], pairs[1].sides[0])
    with pytest.raises(KeyboardInterrupt):
        labeller.label(store.pool, queries_of([pairs[0].sides, new_side]))
    assert [p.sides for p in store.pairs()[2:]] == [pairs[0].sides, new_side]
