"""Conformance results, shared by the suites of every component kind.

``shapebench check KIND NAME`` runs a kind's suite (:mod:`shapebench.kinds.testing` for
descriptors, :mod:`shapebench.matching.conformance` for matchers,
:mod:`shapebench.kinds.conformance` for metrics, methods and datasets); each check is a function
that returns a message, raises ``AssertionError`` (fails), :class:`Skip` (does not apply)
or anything else (a crash inside the component: fails, with its last frame). Standard
library only: the plugin infrastructure below every package.
"""

from __future__ import annotations

import logging
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

logger = logging.getLogger(__name__)


class Skip(Exception):
    """Raised by a check that does not apply to the component."""


@dataclass(frozen=True)
class CheckResult:
    """Outcome of one check. A skipped check (not applicable) counts as passed."""

    name: str
    passed: bool
    message: str = ""
    skipped: bool = False
    seconds: float = 0.0

    @property
    def status(self) -> str:
        """``"pass"``, ``"fail"`` or ``"skip"``."""
        return "skip" if self.skipped else ("pass" if self.passed else "fail")


@dataclass
class ConformanceReport:
    """All check results for one component."""

    target: str
    params: dict[str, Any] = field(default_factory=dict)
    results: list[CheckResult] = field(default_factory=list)
    kind: str = ""

    @property
    def passed(self) -> bool:
        return all(r.passed for r in self.results)

    @property
    def failures(self) -> list[CheckResult]:
        return [r for r in self.results if not r.passed]

    def __getitem__(self, name: str) -> CheckResult:
        for result in self.results:
            if result.name == name:
                return result
        raise KeyError(f"no check named {name!r}; checks: {[r.name for r in self.results]}")

    def run(self, name: str, body: Callable[[], str | None]) -> CheckResult:
        """Run one check, time it and record its result (see the module docstring)."""
        t0 = time.perf_counter()
        try:
            result = CheckResult(name, True, body() or "")
        except Skip as skip:
            result = CheckResult(name, True, str(skip), skipped=True)
        except AssertionError as exc:
            result = CheckResult(name, False, str(exc))
        except Exception as exc:  # noqa: BLE001 - a crash in the component fails the check
            logger.debug("check %s of %s raised", name, self.target, exc_info=True)
            result = CheckResult(name, False, crash_message(exc))
        result = CheckResult(result.name, result.passed, result.message, result.skipped,
                             time.perf_counter() - t0)
        logger.info("%s %s: %s %s", self.target, name, result.status, result.message)
        self.results.append(result)
        return result

    def format_table(self) -> str:
        """A plain-text table: check, status, seconds, message."""
        width = max([len(r.name) for r in self.results] + [5])
        what = f"{self.kind} " if self.kind else ""
        lines = [f"conformance of {what}{self.target}",
                 f"{'check':<{width}}  status  {'time':>6}  message",
                 f"{'-' * width}  ------  {'-' * 6}  -------"]
        for r in self.results:
            status = r.status.upper() if r.status == "fail" else r.status
            lines.append(f"{r.name:<{width}}  {status:<6}  {r.seconds:5.2f}s  {r.message}")
        n_fail = len(self.failures)
        n_skip = sum(r.skipped for r in self.results)
        verdict = "PASSED" if self.passed else f"FAILED ({n_fail} of {len(self.results)})"
        lines.append(f"{verdict}; {n_skip} not applicable")
        return "\n".join(lines)

    def to_dict(self) -> dict[str, Any]:
        """What ``--json`` prints."""
        return {"kind": self.kind, "target": self.target, "passed": self.passed,
                "results": [{"name": r.name, "status": r.status, "message": r.message,
                             "seconds": round(r.seconds, 3)} for r in self.results]}


def crash_message(exc: BaseException) -> str:
    """What a check that raised reports: the exception, its last frame, and hints.

    The last frame (file, line, function, source line) says where in the plugin it broke;
    ``shapebench -vv check ...`` logs the whole traceback. An ``array is not writeable``
    error gets the reason: :class:`~shapebench.geometry.shape.Shape` arrays are read-only.
    """
    message = f"raised {type(exc).__name__}: {exc}"
    frames = traceback.extract_tb(exc.__traceback__)
    if frames:
        last = frames[-1]
        code = f": {last.line.strip()}" if last.line else ""
        message += f" [at {last.filename}:{last.lineno} in {last.name}{code}]"
    text = str(exc).lower()
    if "not writeable" in text or "read-only" in text or "readonly" in text:
        message += (" (Shape.vertices and Shape.faces are read-only: pass np.array(...) "
                    "copies to native code that writes or wants writeable buffers)")
    return message + " (-vv shows the whole traceback)"
