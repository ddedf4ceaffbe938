"""The three disjoint ranges of episode seeds, named once for the whole repository.

A seed fixes an episode's initial state (``env.reset(seed=...)``, ``scripted_episode(task, seed)``).
Keeping the seeds of demonstrations, of tuning and of published numbers apart is what makes a
published success rate a fair estimate of what a user gets on new initial states:

- ``TRAIN``: scripted demonstrations. Training run ``k`` of a study records its own demonstrations
  from ``demo_seeds(k)``, so runs differ in their data as users' runs do.
- ``DEV``: the development range. Every tuning decision (recipe, schedule, checkpoint choice,
  inference mode) and the success-vs-step curves read rollouts on these seeds only.
- ``TEST``: the test range. No decision reads it; every published number comes from it.

The ranges are constants, so results recorded on different machines and sessions stay comparable.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["DEV", "RANGES", "TEST", "TRAIN", "SeedRange", "demo_seeds", "range_of"]


@dataclass(frozen=True)
class SeedRange:
    """A half-open range ``[start, stop)`` of episode seeds with a name and a purpose."""

    name: str
    start: int
    stop: int
    purpose: str

    def __post_init__(self) -> None:
        if not 0 <= self.start < self.stop:
            raise ValueError(f"SeedRange {self.name!r}: need 0 <= start < stop; got [{self.start}, {self.stop})")

    def __contains__(self, seed: object) -> bool:
        return isinstance(seed, int) and self.start <= seed < self.stop

    def __len__(self) -> int:
        return self.stop - self.start

    def first(self, n: int) -> list[int]:
        """The range's first ``n`` seeds: the same ``n`` seeds for every policy, so rows pair."""
        if not 0 < n <= len(self):
            raise ValueError(f"{self.name} range holds {len(self)} seeds; asked for {n}")
        return list(range(self.start, self.start + n))


TRAIN = SeedRange("train", 0, 10_000, "scripted demonstrations")
DEV = SeedRange("dev", 10_000, 20_000, "development rollouts: every tuning decision and curve reads these")
TEST = SeedRange("test", 20_000, 30_000, "test rollouts: published numbers only; no decision reads them")
RANGES = (TRAIN, DEV, TEST)

# Each training run's demonstrations come from its own block of the training range: run k tries
# seeds DEMO_BLOCK * k, DEMO_BLOCK * k + 1, ... (a failed scripted seed is skipped).
DEMO_BLOCK = 1_000


def demo_seeds(run: int) -> SeedRange:
    """The block of training seeds that training run ``run`` records its demonstrations from."""
    if not isinstance(run, int) or not 0 <= run < len(TRAIN) // DEMO_BLOCK:
        raise ValueError(f"run must be an int in [0, {len(TRAIN) // DEMO_BLOCK}); got {run!r}")
    start = TRAIN.start + DEMO_BLOCK * run
    return SeedRange(f"train/run{run}", start, start + DEMO_BLOCK, f"demonstrations of training run {run}")


def range_of(seed: int) -> SeedRange | None:
    """The named range holding ``seed`` (``None`` past the last range)."""
    return next((r for r in RANGES if seed in r), None)
