"""Publishing under faults: concurrent writers, writers that died, and numbers never given twice."""

import multiprocessing
import os
import threading

import pytest

from skills.store import LAST, clean, list_skills, publish, versions


def complete(directory, version):
    (directory / "manifest.json").write_text(f'{{"version": {version}}}\n')


def leftovers(skill_dir):
    return sorted(p.name for p in skill_dir.iterdir()
                  if p.name.startswith(".") and p.name != LAST or (p.is_dir() and not any(p.iterdir())))


def test_a_second_writer_leaves_a_live_writers_incoming_folder_alone(tmp_path):
    started, release = threading.Event(), threading.Event()
    published = {}

    def slow(directory, version):
        started.set()
        assert release.wait(30)
        complete(directory, version)

    writer = threading.Thread(target=lambda: published.setdefault("slow", publish(tmp_path, "pick", slow)))
    writer.start()
    assert started.wait(30)
    incoming = [p for p in (tmp_path / "pick").iterdir() if p.name.startswith(".incoming-")]
    assert [p.name for p in incoming] == [f".incoming-1-{os.getpid()}"]

    fast = publish(tmp_path, "pick", complete)
    assert fast.name == "2" and clean(tmp_path) == [] and incoming[0].is_dir()
    release.set()
    writer.join(30)
    assert published["slow"].name == "1" and versions(tmp_path / "pick") == [1, 2]
    assert leftovers(tmp_path / "pick") == []


def test_a_dead_writers_folder_is_removed_and_its_number_is_not_given_again(tmp_path):
    skill_dir = tmp_path / "pick"
    publish(tmp_path, "pick", complete)
    dead = skill_dir / ".incoming-2-999999"      # nobody holds its flock: its writer is gone
    dead.mkdir()
    (dead / "weights.safetensors").write_bytes(b"half")
    (skill_dir / LAST).write_text("2\n")

    assert clean(tmp_path) == [dead]
    assert publish(tmp_path, "pick", complete).name == "3"
    assert versions(skill_dir) == [1, 3] and leftovers(skill_dir) == []


def test_leftovers_of_the_earlier_layout_are_cleaned_without_reusing_their_numbers(tmp_path):
    """Before `.last-version`, a number was reserved by an empty folder and written in a
    `.incoming-<random>` folder; a kill left both."""
    skill_dir = tmp_path / "pick"
    skill_dir.mkdir()
    (skill_dir / "1").mkdir()
    complete(skill_dir / "1", 1)
    (skill_dir / "2").mkdir()
    (skill_dir / ".incoming-k2x9_q").mkdir()
    (skill_dir / ".incoming-k2x9_q" / "weights.safetensors").write_bytes(b"half")

    assert sorted(p.name for p in clean(tmp_path)) == [".incoming-k2x9_q", "2"]
    assert (skill_dir / LAST).read_text() == "2\n"
    assert publish(tmp_path, "pick", complete).name == "3"
    assert list_skills(tmp_path) == {"pick": [1, 3]}


def test_a_write_that_fails_leaves_nothing_and_its_number_stays_used(tmp_path):
    def failing(directory, version):
        (directory / "weights.safetensors").write_bytes(b"half")
        raise RuntimeError("disk full")

    with pytest.raises(RuntimeError):
        publish(tmp_path, "pick", failing)
    assert leftovers(tmp_path / "pick") == [] and versions(tmp_path / "pick") == []
    assert publish(tmp_path, "pick", complete).name == "2"


def test_a_torn_or_lost_counter_falls_back_on_what_the_folder_shows(tmp_path):
    skill_dir = tmp_path / "pick"
    for _ in range(2):
        publish(tmp_path, "pick", complete)
    (skill_dir / LAST).write_text("")
    (skill_dir / f"{LAST}.4242").write_text("9")    # a counter write killed before its rename
    assert clean(tmp_path) == [skill_dir / f"{LAST}.4242"]
    assert publish(tmp_path, "pick", complete).name == "3"


def _publish_many(store, count):
    for _ in range(count):
        publish(store, "pick", complete)


def test_writers_in_several_processes_get_distinct_numbers(tmp_path):
    context = multiprocessing.get_context("fork")
    workers = [context.Process(target=_publish_many, args=(tmp_path, 5)) for _ in range(4)]
    for w in workers:
        w.start()
    for w in workers:
        w.join(60)
    assert [w.exitcode for w in workers] == [0] * 4
    assert versions(tmp_path / "pick") == list(range(1, 21))
    assert leftovers(tmp_path / "pick") == []


def test_a_folder_no_writer_of_ours_made_is_left_as_it_is(tmp_path):
    """`--store` naming the wrong folder (a photo library) must not empty its numbered folders."""
    (tmp_path / "photos" / "2023").mkdir(parents=True)
    (tmp_path / "photos" / ".incoming-holiday").mkdir()
    assert clean(tmp_path) == []
    assert (tmp_path / "photos" / "2023").is_dir() and (tmp_path / "photos" / ".incoming-holiday").is_dir()
    assert not (tmp_path / "photos" / LAST).exists()


def test_a_name_ending_in_a_newline_is_refused():
    from skills import InvalidArgument
    from skills.store import check_name

    with pytest.raises(InvalidArgument):
        check_name("pick\n")
