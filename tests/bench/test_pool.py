"""heedful.bench.pool: jobs run in worker processes come back in job order, once each."""

from __future__ import annotations

import os

import pytest

from heedful.bench.pool import Runner, default_workers


class Squares:
    """A context whose jobs say which process ran them."""

    def __init__(self) -> None:
        self.closed = False

    def run(self, x: int, offset: int = 0) -> tuple[int, int]:
        return x * x + offset, os.getpid()

    def close(self) -> None:
        self.closed = True


@pytest.mark.parametrize("workers", [1, 2])
def test_results_in_job_order(workers: int) -> None:
    ticks: list[int] = []
    context = Squares()
    with Runner(context, workers) as runner:
        jobs = [(x, 1) for x in range(12)]
        out = runner.map(jobs, lambda: ticks.append(1))
        again = runner.map([(3,)])
    assert [v for v, _ in out] == [x * x + 1 for x in range(12)]
    assert again[0][0] == 9 and len(ticks) == 12 and context.closed
    pids = {pid for _, pid in out}
    assert (pids == {os.getpid()}) if workers == 1 else (os.getpid() not in pids)


@pytest.mark.parametrize("bad", [0, -2, 1.5, True])
def test_workers_checked(bad: object) -> None:
    with pytest.raises(ValueError, match="workers must be an integer >= 1"):
        Runner(Squares(), bad)  # type: ignore[arg-type]


def test_default_workers_is_the_usable_cores() -> None:
    assert 1 <= default_workers() <= (os.cpu_count() or 1)
