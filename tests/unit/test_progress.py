"""The long verbs' progress: a bar on a terminal, whole lines anywhere else."""

import io

from tools.cli.progress import Progress


class Terminal(io.StringIO):
    def isatty(self):
        return True


def lines(stream):
    return stream.getvalue().splitlines()


def count(line):
    """'train ours:  10% 100/1000 epochs, ...' -> '100/1000'"""
    return line.split(": ", 1)[1].split()[1]


def test_off_a_terminal_a_line_at_the_start_the_first_update_and_each_tenth():
    out = io.StringIO()
    with Progress(1000, "train ours", "epoch", stream=out) as bar:
        for n in range(1, 1001):
            bar.update_to(n, loss="0.1")
    text = lines(out)
    assert "\r" not in out.getvalue()
    assert text[0].startswith("train ours:   0% 0/1000 epochs")
    assert text[1].startswith("train ours:   0% 1/1000 epochs") and text[1].endswith("loss=0.1")
    assert [count(t) for t in text[2:]] == [f"{100 * k}/1000" for k in range(1, 11)]


def test_a_count_that_falls_starts_the_tenths_again():
    out = io.StringIO()
    bar = Progress(10, "LASA GShape", "epoch", stream=out)
    for n in (5, 10, 3, 10):                 # a segment split and trained again
        bar.update_to(n)
    counts = [count(t) for t in lines(out)]
    assert counts == ["0/10", "5/10", "10/10", "0/10", "3/10", "10/10"]


def test_advance_counts_one_at_a_time():
    out = io.StringIO()
    bar = Progress(4, "eval", "episode", stream=out)
    for _ in range(4):
        bar.advance(task="ketchup")
    assert bar.n == 4 and count(lines(out)[-1]) == "4/4"


def test_quiet_writes_nothing():
    out = io.StringIO()
    bar = Progress(10, "eval", "episode", quiet=True, stream=out)
    bar.update_to(10)
    bar.close()
    assert out.getvalue() == ""


def test_on_a_terminal_a_tqdm_bar():
    out = Terminal()
    with Progress(10, "train ours", "epoch", stream=out) as bar:
        bar.update_to(4, loss="0.5")
        bar.update_to(2)                       # starts again
        bar.update_to(10)
    assert "\r" in out.getvalue() and "10/10" in out.getvalue() and "epoch" in out.getvalue()
