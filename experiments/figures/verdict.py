"""A claim's verdict as one record, which every study's report renders: the claim,
its rule in words, the numbers the rule read, and the outcome, with its one-line
reason made from those numbers."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping


@dataclasses.dataclass(frozen=True)
class Verdict:
    """One claim's verdict.

    Attributes:
        claim: what is claimed, as the report names it.
        rule: the rule that decides it, in words.
        numbers: the rows the rule read (comparisons, ratios), as the tables show them.
        outcome: what the rule gives (``holds``, ``partly``, ``does not hold``,
            ``pending``; or a study's own words, such as ``it learns sooner``).
        reason: the outcome's one-line reason, from the same numbers.
        alone: the outcome on the study's first seeds alone, where it reads one.
    """

    claim: str
    rule: str
    numbers: tuple[Mapping, ...]
    outcome: str
    reason: str
    alone: str | None = None

    def statement(self) -> str:
        """``**claim: outcome (reason).**``, as a sentence of its own."""
        return f"**{self.claim}: {self.outcome} ({self.reason}).**"
