"""External relevance: the thread-safe store, its use by TaskRelevance, and the JSON-lines reader."""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from heedful.scene.external import ExternalRelevance, JsonlRelevanceReader
from heedful.scene.relevance import SceneState, TaskRelevance, build_task_relevance


def _state(t: float) -> SceneState:
    return SceneState(
        t=t,
        track_ids=np.array([2, 3, 4]),
        xyxy=np.array([[0, 0, 10, 10], [20, 0, 30, 10], [40, 0, 50, 10]], float),
        class_name=np.array(["cup", "book", "cup"], dtype=object),
        moving=np.zeros(3, bool),
        poses={},
        layout_name=None,
    )


def test_per_track_and_per_class_latest_wins() -> None:
    store = ExternalRelevance()
    store.set_class("cup", 0.4)
    store.set_class("cup", 0.9)
    store.set_track(3, 0.7, fixed=True)
    tracks, classes = store.poll(0.0)
    assert classes["cup"].relevance == 0.9 and tracks[3].relevance == 0.7 and tracks[3].fixed
    store.set_track(3, None)  # removes
    assert 3 not in store.poll(0.1)[0]


def test_timed_updates_wait_for_the_stream() -> None:
    store = ExternalRelevance()
    store.submit({"t": 1.0, "class": "book", "relevance": 0.8})
    store.submit({"t": 2.0, "class": "book", "relevance": 0.1})
    assert "book" not in store.poll(0.5)[1]
    assert store.poll(1.0)[1]["book"].relevance == 0.8
    assert store.poll(5.0)[1]["book"].relevance == 0.1


@pytest.mark.parametrize(
    "bad",
    [
        {"relevance": 0.5},
        {"track_id": 1, "class": "cup", "relevance": 0.5},
        {"track_id": "1", "relevance": 0.5},
        {"class": "cup", "relevance": 1.5},
        {"class": "cup"},
        {"class": "cup", "relevance": 0.5, "t": "soon"},
        [1, 2],
    ],
)
def test_bad_updates_are_refused(bad: object) -> None:
    with pytest.raises(ValueError):
        ExternalRelevance().submit(bad)  # type: ignore[arg-type]


def test_store_is_thread_safe() -> None:
    store = ExternalRelevance()
    start, done = threading.Barrier(9), threading.Event()
    polls = []

    def writer(k: int) -> None:
        start.wait()
        for i in range(500):
            store.set_track(k, (i % 100) / 100)
            store.set_class(f"c{k}", 0.5)

    def poller() -> None:
        start.wait()
        while True:  # polls while the writers write, and once after
            stop = done.is_set()
            polls.append(len(store.poll(0.0)[0]))
            if stop:
                return

    threads = [threading.Thread(target=writer, args=(k,)) for k in range(8)]
    reader = threading.Thread(target=poller)
    for th in [*threads, reader]:
        th.start()
    for th in threads:
        th.join()
    done.set()
    reader.join()
    tracks, classes = store.poll(0.0)
    assert {k: v.relevance for k, v in tracks.items()} == {k: 0.99 for k in range(8)}  # each one's last
    assert len(classes) == 8 and polls[-1] == 8


def test_external_values_apply_on_the_next_frame() -> None:
    store = ExternalRelevance()
    model = TaskRelevance("generic", external=store)
    assert model.relevance(_state(0.0)).tolist() == pytest.approx([0.3, 0.3, 0.3])
    store.set_class("cup", 0.9)  # a prior: the cups start from it
    store.set_track(3, 0.6, fixed=True)  # the output itself
    r = model.relevance(_state(1 / 30))
    assert r.tolist() == pytest.approx([0.9, 0.6, 0.9])
    store.set_track(4, 0.05, fixed=True)  # a track value wins over its class'
    assert model.relevance(_state(2 / 30))[2] == pytest.approx(0.05)


def test_jsonl_reader_reads_complete_lines(tmp_path: Path) -> None:
    path = tmp_path / "rel.jsonl"
    store = ExternalRelevance()
    reader = JsonlRelevanceReader(path, store)
    assert reader.read_available() == 0  # no file yet
    with path.open("w") as fh:
        fh.write('{"t": 0.0, "track_id": 3, "relevance": 0.9}\nnot json\n{"class": "cup", "rel')
    assert reader.read_available() == 1 and len(reader.errors) == 1 and "rel.jsonl:2" in reader.errors[0]
    assert store.poll(0.0)[0][3].relevance == 0.9
    with path.open("a") as fh:
        fh.write('evance": 0.8}\n')
    assert reader.read_available() == 1 and store.poll(0.0)[1]["cup"].relevance == 0.8
    path.write_text('{"class": "book", "relevance": 0.7}\n')  # truncated and rewritten
    assert reader.read_available() == 1 and store.poll(0.0)[1]["book"].relevance == 0.7
    reader.stop()


def test_jsonl_reader_tails_in_the_background(tmp_path: Path) -> None:
    path = tmp_path / "rel.jsonl"
    path.write_text("")
    store = ExternalRelevance()
    with JsonlRelevanceReader(path, store, poll_s=0.01) as reader:
        with path.open("a") as fh:
            for k in range(5):
                fh.write(json.dumps({"track_id": k, "relevance": 0.5}) + "\n")
                fh.flush()
        deadline = time.time() + 5
        while reader.lines < 5 and time.time() < deadline:
            time.sleep(0.01)
    assert sorted(store.poll(0.0)[0]) == [0, 1, 2, 3, 4]


def test_build_task_relevance_reads_the_file_before_the_first_frame(tmp_path: Path) -> None:
    path = tmp_path / "rel.jsonl"
    path.write_text('{"class": "book", "relevance": 0.95, "fixed": true}\n')
    model, reader = build_task_relevance("eating", str(path))
    assert reader is not None
    try:
        assert model.relevance(_state(0.0))[1] == pytest.approx(0.95)
    finally:
        reader.stop()
    assert build_task_relevance("reading")[1] is None


def test_an_external_objective_change_is_an_event() -> None:
    store = ExternalRelevance()
    model = TaskRelevance("eating", external=store)
    store.submit({"t": 0.1, "objective": "reading"})
    with pytest.raises(ValueError, match="unknown objective 'cooking'"):
        store.submit({"objective": "cooking"})  # not a profile: refused where it is submitted
    r0 = model.relevance(_state(0.0))
    assert model.objective.name == "eating" and model.events == []
    r1 = model.relevance(_state(0.1))
    assert model.objective.name == "reading"
    assert model.events[-1] == {"t": 0.1, "event": "objective", "from": "eating", "to": "reading"}
    assert r0[0] > 0.5 > r1[0] and r1[1] > 0.5 > r0[1]  # the cup and the book swap
    with pytest.raises(ValueError, match="exactly one"):
        store.submit({"objective": "reading", "class": "cup", "relevance": 0.5})


def test_the_feed_names_objective_files_only_from_the_allowed_folder(tmp_path: Path) -> None:
    """A feed line naming any file made the frame loop read and parse it (a 35 s stall on a big
    file): objective files come only from the folder given, and are resolved on the submitting
    (the feed reader's) thread, so the loop only swaps an Objective in."""
    allowed = tmp_path / "objectives"
    allowed.mkdir()
    good = allowed / "kitchen.json"
    good.write_text('{"name": "kitchen", "priors": {"cup": 0.9}}')
    elsewhere = tmp_path / "secret.json"
    elsewhere.write_text('{"name": "secret", "priors": {"cup": 0.1}}')
    store = ExternalRelevance(objectives_dir=allowed)
    with pytest.raises(ValueError, match="must be a file in"):
        store.submit({"objective": str(elsewhere)})
    with pytest.raises(ValueError, match="must be a file in"):
        store.submit({"objective": str(allowed / ".." / "secret.json")})  # no way out of the folder
    store.submit({"objective": str(good)})
    resolved = store.poll_objective(0.0)
    assert resolved is not None and resolved.name == "kitchen"  # already an Objective
    with pytest.raises(ValueError, match="--objectives-dir"):
        ExternalRelevance().submit({"objective": str(good)})  # no folder given: no files at all
    ExternalRelevance().submit({"objective": "reading"})  # profiles always
