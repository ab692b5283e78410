"""Progress of the long verbs (train, eval, lasa) on stderr.

On a terminal, a tqdm bar. Anywhere else (a log file, a pipe, CI) a bar's carriage returns
would make one line of a whole run, so there it is a plain line at the start, at the first
update and at each further tenth of the total.
"""

import sys
import time

from tqdm import tqdm


class Progress:
    """Counts up to `total`; a count below the last one starts again (a segment split and trained
    again, the next LASA shape)."""

    def __init__(self, total: int, desc: str, unit: str, quiet: bool = False, stream=None):
        self.total, self.desc, self.unit, self.quiet = total, desc, unit, quiet
        self.stream = stream if stream is not None else sys.stderr
        self.n = 0
        self._bar = None
        if quiet:
            return
        if self.stream.isatty():
            self._bar = tqdm(total=total, desc=desc, unit=unit, file=self.stream)
        else:
            self._restart()

    def _restart(self) -> None:
        self._start, self._tenth = time.perf_counter(), None
        self._line({})

    def update_to(self, n: int, **postfix) -> None:
        if self.quiet:
            self.n = n
            return
        if n < self.n:
            if self._bar is not None:
                self._bar.reset()
            else:
                self._restart()
            self.n = 0
        if self._bar is not None:
            self._bar.update(n - self.n)
            self._bar.set_postfix(**postfix)
        else:
            tenth = 10 * n // self.total if self.total else 10
            if tenth != self._tenth:
                self._tenth = tenth
                self._line(postfix, n)
        self.n = n

    def advance(self, **postfix) -> None:
        self.update_to(self.n + 1, **postfix)

    def _line(self, postfix: dict, n: int = 0) -> None:
        share = 100 * n / self.total if self.total else 100.0
        fields = "".join(f", {k}={v}" for k, v in postfix.items())
        elapsed = time.perf_counter() - self._start
        print(f"{self.desc}: {share:3.0f}% {n}/{self.total} {self.unit}s, {elapsed:.1f} s{fields}",
              file=self.stream, flush=True)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()
