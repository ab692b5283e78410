"""One check's outcome, and the report of a run in text and JSON."""

import json
from dataclasses import asdict, dataclass

PASS, FAIL, SKIP, WARN = "PASS", "FAIL", "SKIP", "WARN"


@dataclass(frozen=True)
class Result:
    """`status` PASS / FAIL / SKIP / WARN; `measured` what the kit saw, `expected` what the contract
    asks. SKIP and WARN say why in `measured`; only FAIL fails a run."""

    name: str
    status: str
    measured: str
    expected: str

    @property
    def failed(self) -> bool:
        return self.status == FAIL


def verdict(name: str, ok: bool, measured: str, expected: str) -> Result:
    return Result(name, PASS if ok else FAIL, measured, expected)


def skip(name: str, why: str, expected: str = "") -> Result:
    return Result(name, SKIP, why, expected)


@dataclass(frozen=True)
class Report:
    robot: str
    driver: str             # the description's driver name, "" when none answered
    stepping: str
    results: tuple[Result, ...]

    @property
    def passed(self) -> bool:
        return not any(r.failed for r in self.results)

    def text(self) -> str:
        width = max((len(r.name) for r in self.results), default=0)
        lines = [f"driver-check {self.robot}: {self.driver or 'no driver'} ({self.stepping or '?'})"]
        for r in self.results:
            lines.append(f"{r.status}  {r.name:{width}s}  {r.measured}" + (f"  [expected: {r.expected}]"
                                                                          if r.expected else ""))
        counts = {s: sum(r.status == s for r in self.results) for s in (PASS, FAIL, SKIP, WARN)}
        tally = ", ".join(f"{n} {s}" for s, n in counts.items() if n)
        lines.append(f"{'passed' if self.passed else 'FAILED'}: {tally}")
        return "\n".join(lines)

    def json(self) -> str:
        return json.dumps({"robot": self.robot, "driver": self.driver, "stepping": self.stepping,
                           "passed": self.passed, "checks": [asdict(r) for r in self.results]}, indent=2)
