"""The streams on Ray (heedful.scale.sim): actors per stream and a device actor make the same
decisions, and so the same figures, as the in-process replay on the simulated clock. One local Ray
instance for the module (2 CPUs, usage statistics off); marked slow (Ray takes seconds to start),
run in CI."""

from __future__ import annotations

import pytest
from stream_traces import PROFILE, two_traces

from heedful.bench.multistream import StreamMix, mix
from heedful.bench.trace import Trace

pytestmark = pytest.mark.slow
ray = pytest.importorskip("ray", reason="the ray extra (bash scripts/install-extras.sh ray)")


@pytest.fixture(scope="module")
def traces(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Trace]:
    return two_traces(tmp_path_factory)


@pytest.fixture(scope="module")
def local_ray() -> object:
    from heedful.scale import init

    rt = init(num_cpus=2)
    yield rt
    rt.shutdown()


def _decisions(frames: list) -> list[list[tuple]]:
    return [
        [(f.index, tuple(f.started), tuple(f.pose_started), tuple(sorted(f.run_ms.items()))) for f in s]
        for s in frames
    ]


@pytest.mark.parametrize("policy", ["shared", "independent", "parallel"])
def test_ray_makes_the_same_decisions_as_one_process(
    traces: dict[str, Trace], local_ray: object, policy: str
) -> None:
    from heedful.scale.sim import replay_on_ray

    mixed = StreamMix(mix(traces, 3), traces, PROFILE, 0.3)
    here = mixed.replay(policy)
    there, timing = replay_on_ray(mixed, policy)
    assert _decisions(there) == _decisions(here)
    assert sum(len(f.started) for s in here for f in s) > 20  # the streams did run modules
    assert mixed.score(there) == mixed.score(here)
    assert timing["frames"] == sum(len(s) for s in here)


def test_round_robin_is_refused_on_ray(traces: dict[str, Trace], local_ray: object) -> None:
    from heedful.scale.sim import replay_on_ray

    with pytest.raises(ValueError, match="round-robin"):
        replay_on_ray(StreamMix(mix(traces, 2), traces, PROFILE, 0.3), "round-robin")
