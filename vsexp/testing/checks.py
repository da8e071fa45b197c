"""A check: one named test of the contract, raising an AssertionError that names it."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass


@dataclass(frozen=True)
class Check:
    """One check of one subject (a feature type's or a law's name): `check()` runs it and
    raises AssertionError("<subject>: check <name> failed: ...") if the subject breaks it."""

    subject: str
    name: str
    run: Callable[[], None]

    def __call__(self) -> None:
        try:
            self.run()
        except AssertionError as e:
            raise AssertionError(f"{self.subject}: check {self.name} failed: {e}") from e

    def __repr__(self) -> str:  # pytest's id of a parametrised check
        return self.name


def run_all(checks: Iterator[Check]) -> list[str]:
    """Run every check in order, stopping at the first that fails; the names of those run."""
    done = []
    for check in checks:
        check()
        done.append(check.name)
    return done
