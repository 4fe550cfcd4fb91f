"""Watching changes nothing: a watched training writes the metrics an unwatched one writes."""

from tunekit.events import watching


def rows_of(folder):
    from tunekit.experiment.loop import WALL_CLOCK_KEYS

    return [{k: v for k, v in row.items() if k not in WALL_CLOCK_KEYS} for row in folder.read_metrics()]


def test_a_watched_training_writes_the_same_metrics(fresh_plugins, tmp_path):
    from tests.experiment.conftest import tiny
    from tunekit.experiment.runner import run
    from tunekit.view.feed import Feed

    plain = run(tiny(**{"train.env_steps": 160}), out=tmp_path / "plain")
    feed = Feed()
    with watching(feed.watch):
        watched = run(tiny(**{"train.env_steps": 160}), out=tmp_path / "watched")
    feed.drain_now()
    assert feed.sweep_count > 0 and feed.episodes["episode"]  # it was watched: traces and rows arrived
    assert rows_of(watched.folder) == rows_of(plain.folder)
