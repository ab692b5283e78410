"""Session logs cut short, damaged or still being written: what reading, info and recover make of them."""

import msgspec
import pytest
from mcap.reader import make_reader

from robots.protocol import keys, messages as m
from service import logfile
from service.recorder import Recorder
from skills.errors import NotFound
from tests.session_logs import ROBOT, T0, goal, state


def test_recover_rewrites_a_truncated_file_into_a_valid_indexed_one(tmp_path):
    path = tmp_path / "full.mcap"
    with Recorder(path) as rec:
        for i in range(50):
            rec.write_message(keys.robot_key(ROBOT, keys.STATE), state(i), T0 + i)
            if i % 10 == 9:
                rec.flush()         # a chunk of 10, as the flusher closes one every 50 ms
    data = path.read_bytes()
    with open(path, "rb") as f:
        third_chunk = make_reader(f).get_summary().chunk_indexes[2].chunk_start_offset
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: third_chunk + 5])     # + 5: the cut lands inside the third chunk
    salvaged = list(logfile.read_messages(cut))
    assert len(salvaged) == 20
    assert [msgspec.json.decode(r.data)["seq"] for r in salvaged] == list(range(len(salvaged)))
    damaged = logfile.info(cut)
    assert not damaged.complete and "truncated" in damaged.damage

    out = tmp_path / "cut.recovered.mcap"
    assert logfile.recover(cut, out) == len(salvaged)
    with open(out, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary.statistics.message_count == len(salvaged)
        assert summary.chunk_indexes, "the recovered file is indexed"
        assert [s.data for s in summary.schemas.values()] == [m.json_schema(m.RobotState)]
        assert [r.data for _, _, r in reader.iter_messages()] == [r.data for r in salvaged]
    assert logfile.info(out).complete


def test_missing_empty_and_foreign_files_are_typed_errors(tmp_path):
    with pytest.raises(NotFound):
        logfile.info(tmp_path / "none.mcap")
    (tmp_path / "empty.mcap").write_bytes(b"")
    with pytest.raises(logfile.LogCorrupt, match="empty"):
        logfile.read_messages(tmp_path / "empty.mcap")
    (tmp_path / "notes.mcap").write_text("not a log")
    with pytest.raises(logfile.LogCorrupt, match="not an MCAP file"):
        logfile.info(tmp_path / "notes.mcap")


def test_a_file_its_writer_still_has_open_is_told_from_a_killed_writer_s(tmp_path):
    # Read right after `invoke --wait`, a goal's log (open a moment longer for messages in
    # flight) read as a killed writer's, and `log info` said to recover it.
    from tools.cli.log import render_info

    path = tmp_path / "open.mcap"
    rec = Recorder(path)
    for i in range(5):
        rec.write_message(keys.robot_key(ROBOT, keys.STATE), state(i), T0 + i)
    rec.flush()
    live = logfile.info(path)
    assert not live.complete and live.being_written and live.messages == 5
    assert "BEING WRITTEN" in render_info(live) and "recover" not in render_info(live)
    assert "still being written" in logfile.reading_note(path)
    with pytest.raises(logfile.InvalidArgument, match="still being written"):
        logfile.recover(path, tmp_path / "copy.mcap")
    killed = tmp_path / "killed.mcap"
    killed.write_bytes(path.read_bytes())              # the same bytes, no writer holding them
    assert not logfile.info(killed).being_written and "INCOMPLETE" in render_info(logfile.info(killed))
    rec.close()
    done = logfile.info(path)
    assert done.complete and not done.being_written


def test_a_file_just_created_holds_nothing_yet_while_its_writer_has_it_open(tmp_path):
    # Read before its writer flushed the magic, a goal's new log was "empty: its writer stopped
    # before writing anything (kill -9)", and a reader waiting for its first message failed.
    from service.recorder import create_new
    from skills.mcap_file import MAGIC, being_written
    from tools.cli.log import render_info

    path = tmp_path / "new.mcap"
    with create_new(path) as file:
        # under its own name it is held from the start (it was unheld between open and flock)
        assert [p.name for p in tmp_path.iterdir()] == ["new.mcap"] and being_written(path)
        with pytest.raises(FileExistsError):            # never overwritten, and nothing left behind
            create_new(path)
        assert [p.name for p in tmp_path.iterdir()] == ["new.mcap"]
        for written in (b"", MAGIC[:3]):
            file.write(written)
            file.flush()
            live = logfile.info(path)
            assert live.being_written and live.messages == 0 and not live.goals
            assert "BEING WRITTEN" in render_info(live) and list(logfile.read_messages(path)) == []
            assert "still being written" in logfile.reading_note(path)
            with pytest.raises(logfile.InvalidArgument, match="still being written"):
                logfile.recover(path, tmp_path / "copy.mcap")
    with pytest.raises(logfile.LogCorrupt, match="ends inside the MCAP magic"):      # closed, never finished
        logfile.info(path)


def test_a_goal_the_log_holds_no_end_of_says_so_unless_the_file_is_still_being_written(tmp_path):
    # A killed service's log, and its recovered copy, read "running" as if the goal still ran.
    from tools.cli.log import render_info

    path = tmp_path / "open.mcap"
    rec = Recorder(path)
    rec.write_message(keys.goal_status(ROBOT, "g1"), goal("g1", 0, "running"), T0)
    rec.flush()
    assert logfile.NO_END not in render_info(logfile.info(path))        # it may well still run
    killed = tmp_path / "killed.mcap"
    killed.write_bytes(path.read_bytes())
    assert f"running ({logfile.NO_END})" in render_info(logfile.info(killed))
    # the plot's title says what log info says (it called a goal still being logged unended)
    from tools.plot_run import outcome
    assert (outcome(path, "g1"), outcome(killed, "g1")) == (", running", f", running ({logfile.NO_END})")
    rec.close()


def test_a_file_cut_inside_its_magic_says_so(tmp_path):
    (tmp_path / "five.mcap").write_bytes(b"\x89MCAP")
    with pytest.raises(logfile.LogCorrupt, match="ends inside the MCAP magic"):
        logfile.info(tmp_path / "five.mcap")


def _chunked(path, compression="zstd"):
    """40 states in 4 chunks of 10; the chunks' index entries."""
    with Recorder(path, compression=compression) as rec:
        for i in range(40):
            rec.write_message(keys.robot_key(ROBOT, keys.STATE), state(i), T0 + i)
            if i % 10 == 9:
                rec.flush()
    with open(path, "rb") as f:
        return make_reader(f).get_summary().chunk_indexes


def _seqs(path) -> list[int]:
    return [msgspec.json.decode(r.data)["seq"] for r in logfile.read_messages(path) if r.topic.endswith("/state")]


def _data_end(data: bytes) -> int:
    """Where a finished file's data end record starts: a killed writer's file ends before it."""
    at = 8
    while data[at] != 0x0F:
        at += 9 + int.from_bytes(data[at + 1:at + 9], "little")
    return at


@pytest.mark.parametrize("compression", ["zstd", "lz4"])
def test_a_damaged_compressed_chunk_is_skipped_and_reading_goes_on(tmp_path, compression):
    # Reading used to stop at the first damage: one bad chunk lost the rest of the file.
    path = tmp_path / "log.mcap"
    chunks = _chunked(path, compression)
    data = path.read_bytes()
    for n, index in enumerate(chunks[1:3]):        # one finished file, one cut short as a kill leaves it
        damaged = bytearray(data)
        middle = index.chunk_start_offset + index.chunk_length // 2
        damaged[middle:middle + 16] = bytes(16)
        broken = tmp_path / f"broken{n}.mcap"
        broken.write_bytes(damaged if n == 0 else damaged[: chunks[3].chunk_start_offset + 5])
        lost = range(10 * (n + 1), 10 * (n + 2))
        kept = range(40) if n == 0 else range(30)
        assert _seqs(broken) == [i for i in kept if i not in lost]
        damage = logfile.info(broken).damage
        assert damage.startswith(f"bytes {index.chunk_start_offset}-") and "skipped" in damage
        assert ("truncated" in damage) == (n == 1)


def test_a_file_cut_between_two_chunks_is_still_truncated(tmp_path):
    # A kill can leave the file ending on a record's boundary: with no data end, it is cut short.
    path = tmp_path / "log.mcap"
    chunks = _chunked(path)
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(path.read_bytes()[:chunks[2].chunk_start_offset])
    assert _seqs(cut) == list(range(20))
    log = logfile.info(cut)
    assert not log.complete and log.damage == f"reading stopped at byte {chunks[2].chunk_start_offset}: the file is truncated (no footer)"


def test_a_chunk_whose_length_is_damaged_is_passed_over_to_the_next_chunk(tmp_path):
    path = tmp_path / "log.mcap"
    chunks = _chunked(path)
    damaged = bytearray(path.read_bytes())
    damaged[chunks[1].chunk_start_offset + 1:chunks[1].chunk_start_offset + 9] = (7).to_bytes(8, "little")
    path.write_bytes(damaged)
    assert _seqs(path) == [*range(10), *range(20, 40)]
    assert f"bytes {chunks[1].chunk_start_offset}-{chunks[2].chunk_start_offset} skipped" in logfile.info(path).damage


@pytest.mark.parametrize("opcode, said", [(0x07, "skipped"), (0x0B, "no MCAP record there (opcode 0x0b"),
                                          (0x05, "the data section's CRC does not match")])
def test_a_chunk_whose_opcode_is_damaged_is_damage_not_an_empty_index(tmp_path, opcode, said):
    # A message index, statistics or a message where the chunk was: taken as read whole, unnoted.
    path = tmp_path / "log.mcap"
    chunks = _chunked(path)
    damaged = bytearray(path.read_bytes())
    damaged[chunks[1].chunk_start_offset] = opcode
    path.write_bytes(damaged)
    assert _seqs(path) == [*range(10), *range(20, 40)]
    assert said in logfile.info(path).damage


def test_a_chunk_whose_length_runs_into_the_next_keeps_the_next(tmp_path):
    path = tmp_path / "log.mcap"
    chunks = _chunked(path)
    damaged = bytearray(path.read_bytes())
    grown = chunks[2].chunk_start_offset + chunks[2].chunk_length // 2 - chunks[1].chunk_start_offset - 9
    damaged[chunks[1].chunk_start_offset + 1:chunks[1].chunk_start_offset + 9] = grown.to_bytes(8, "little")
    path.write_bytes(damaged)
    assert _seqs(path) == [*range(10), *range(20, 40)]      # chunk 1's frame is damaged; chunk 2 reads whole


def test_metadata_after_a_damaged_chunk_of_a_killed_file_is_kept(tmp_path):
    path = tmp_path / "log.mcap"
    with Recorder(path, flush_interval_s=None) as rec:
        for i in range(30):
            rec.write_message(keys.robot_key(ROBOT, keys.STATE), state(i), T0 + i)
            if i % 10 == 9:
                rec.flush()
                rec.add_metadata(f"clock{i}", {"offset_ns": str(i)})
    with open(path, "rb") as f:
        chunks = make_reader(f).get_summary().chunk_indexes
    data = path.read_bytes()
    damaged = bytearray(data[:_data_end(data)])
    damaged[chunks[1].chunk_start_offset + 1:chunks[1].chunk_start_offset + 9] = (7).to_bytes(8, "little")
    killed = tmp_path / "killed.mcap"
    killed.write_bytes(damaged)
    log = logfile.info(killed)
    assert [name for name, _ in log.metadata_records] == ["clock9", "clock19", "clock29"]
    assert _seqs(killed) == [*range(10), *range(20, 30)]


def test_the_channels_of_a_skipped_first_chunk_come_from_a_finished_file_s_summary(tmp_path):
    # A killed file has no other record of them: its messages on them are lost, and counted.
    path = tmp_path / "log.mcap"
    chunks = _chunked(path)
    damaged = bytearray(path.read_bytes())
    damaged[chunks[0].chunk_start_offset + chunks[0].chunk_length - 8] ^= 0xFF
    path.write_bytes(damaged)
    assert _seqs(path) == list(range(10, 40))
    killed = tmp_path / "killed.mcap"
    killed.write_bytes(damaged[:chunks[3].chunk_start_offset + 5])
    assert _seqs(killed) == []
    assert "20 messages name a channel or schema that no readable record defines" in logfile.info(killed).damage


def test_recover_keeps_what_follows_a_damaged_chunk(tmp_path):
    path = tmp_path / "log.mcap"
    chunks = _chunked(path)
    damaged = bytearray(path.read_bytes())
    damaged[chunks[1].chunk_start_offset + chunks[1].chunk_length - 8] ^= 0xFF
    killed = tmp_path / "killed.mcap"
    killed.write_bytes(damaged[:chunks[3].chunk_start_offset + 5])
    out = tmp_path / "recovered.mcap"
    assert logfile.recover(killed, out) == 20
    assert _seqs(out) == [*range(10), *range(20, 30)]
    recovered = logfile.info(out)
    assert recovered.complete and recovered.damage == ""
    assert "skipped" in recovered.metadata["recovered"]["skipped"] and "truncated" in recovered.metadata["recovered"]["stopped"]
    notes = [r for r in logfile.read_messages(out) if logfile.is_gap(r)]       # where the hole is
    assert len(notes) == 1 and notes[0].topic == keys.robot_key(ROBOT, keys.LOG) and notes[0].log_time_ns == T0 + 20


@pytest.mark.parametrize("cut", [False, True])
def test_any_few_flipped_bytes_read_up_to_the_damage_or_are_log_corrupt(tmp_path, cut):
    """Seeded byte flips anywhere in a zstd log, finished or cut short as a kill leaves it:
    every read either works or raises a typed error, never another exception."""
    import random

    from skills.errors import SkillError

    path = tmp_path / "log.mcap"
    with Recorder(path) as rec:
        for i in range(300):
            rec.write_message(keys.robot_key(ROBOT, keys.STATE), state(i), T0 + i)
            if i % 50 == 49:
                rec.flush()
    data = path.read_bytes()
    data = data[: 2 * len(data) // 3] if cut else data
    broken = tmp_path / "broken.mcap"
    for trial in range(60):
        rng = random.Random(trial)
        damaged = bytearray(data)
        for _ in range(rng.randrange(1, 4)):
            damaged[rng.randrange(8, len(damaged))] ^= rng.randrange(1, 256)
        broken.write_bytes(damaged)
        try:
            read = len(list(logfile.read_messages(broken)))
            logfile.info(broken)
        except SkillError:
            continue
        assert read <= 300
