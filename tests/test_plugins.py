"""Modules as plugins: a stage written outside heedful (examples/aruco), registered through an
entry point in a dist-info folder on the path (no build, no network), found, scheduled and
recorded like the built-in ones."""

from __future__ import annotations

import json
import sys
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import pytest

import heedful
from heedful.bench.policies import IntervalPolicy
from heedful.config import Config, ConfigError
from heedful.pipeline import FrameRecord, Pipeline
from heedful.stages import plugins
from heedful.stages.base import Stage, in_dependency_order
from heedful.synthetic import Actor, SyntheticScene, TruthDetector

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "aruco"
PACKAGE = Path(heedful.__file__).resolve().parent
FPS = 30.0
MARKER_PX = 60


@dataclass
class MarkerScene(SyntheticScene):
    """A synthetic scene with ArUco markers pasted on it: (id, top-left at t=0, velocity px/s,
    seconds from which it is in view)."""

    markers: list[tuple[int, tuple[float, float], tuple[float, float], float]] = field(default_factory=list)

    def marker_box(self, marker_id: int, t: float) -> np.ndarray | None:
        for mid, (x, y), (vx, vy), since in self.markers:
            if mid == marker_id and t >= since:
                x0, y0 = x + vx * t, y + vy * t
                return np.array([x0, y0, x0 + MARKER_PX, y0 + MARKER_PX])
        return None

    def render(self, t: float) -> np.ndarray:
        image = super().render(t)
        dictionary = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50)
        for mid, *_ in self.markers:
            box = self.marker_box(mid, t)
            if box is None:
                continue
            x0, y0 = int(round(box[0])), int(round(box[1]))
            pad = 10  # the white quiet zone a printed marker has around it
            image[y0 - pad : y0 + MARKER_PX + pad, x0 - pad : x0 + MARKER_PX + pad] = 255
            image[y0 : y0 + MARKER_PX, x0 : x0 + MARKER_PX] = cv2.aruco.generateImageMarker(
                dictionary, mid, MARKER_PX
            )[..., None]
        return image


def _scene() -> MarkerScene:
    return MarkerScene(
        width=640,
        height=360,
        fps=FPS,
        actors=[Actor("person", (420, 80), (80, 200), (0.0, 0.0))],
        markers=[(7, (60.0, 100.0), (40.0, 0.0), 0.0), (3, (250.0, 240.0), (0.0, 0.0), 1.0)],
    )


@pytest.fixture
def example_installed(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator[Path]:
    """The example as a user installs it, without a build: its folder and a dist-info folder
    declaring its entry point on ``sys.path``. Adding it changes nothing under src/heedful."""
    assert not EXAMPLE.resolve().is_relative_to(PACKAGE)
    for path in PACKAGE.rglob("*.py"):  # heedful itself knows nothing of the example
        assert "heedful_aruco" not in path.read_text(), path
    site = tmp_path / "site"
    info = site / "heedful_aruco-0.1.0.dist-info"
    info.mkdir(parents=True)
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: heedful-aruco\nVersion: 0.1.0\n")
    (info / "entry_points.txt").write_text("[heedful.modules]\naruco = heedful_aruco:make_stage\n")
    monkeypatch.syspath_prepend(str(EXAMPLE))
    monkeypatch.syspath_prepend(str(site))
    yield site
    sys.modules.pop("heedful_aruco", None)


def test_the_example_is_found_through_its_entry_point(example_installed: Path) -> None:
    assert "aruco" in plugins.installed()
    stage = plugins.load("aruco")
    assert stage.name == "aruco" and stage.runs_on == "frame"
    assert not Path(sys.modules["heedful_aruco"].__file__ or "").resolve().is_relative_to(PACKAGE)
    assert plugins.parse_modules("detector, pose,aruco") == ["detector", "pose", "aruco"]
    assert plugins.resolve_modules("detector,aruco", "wholebody") == ("none", ["detector", "aruco"])
    assert Config(worth={"aruco": 0.2}).worth_of("aruco") == 0.2  # a config may price it


def test_unknown_or_ill_declared_modules_are_refused(example_installed: Path) -> None:
    with pytest.raises(
        ValueError, match="unknown module 'bogus'.*installed: detector, pose, body, hands, face, aruco"
    ):
        plugins.parse_modules("detector,bogus")
    with pytest.raises(ValueError, match="the detector is needed"):
        plugins.parse_modules("aruco")
    with pytest.raises(ValueError, match="'aruco' named twice"):
        plugins.parse_modules("detector,aruco,aruco")
    with pytest.raises(ValueError, match="names pose but --pose is none"):
        plugins.resolve_modules("detector,pose", "none")
    with pytest.raises(ConfigError, match="unknown module 'markers'"):
        Config(worth={"markers": 1.0})

    class Needy(Stage):
        name, depends_on = "needy", ("hands",)

    with pytest.raises(ValueError, match="depends on hands, which is not scheduled"):
        in_dependency_order([Needy(None)])


def test_without_the_example_it_is_not_known() -> None:
    assert "aruco" not in plugins.installed()
    with pytest.raises(ConfigError, match="unknown module 'aruco'"):
        Config(worth={"aruco": 0.2})


def _run(scene: MarkerScene, seconds: float, **kwargs: object) -> list[FrameRecord]:
    pipe = Pipeline(TruthDetector(scene), None, Config(), stages=[plugins.load("aruco")], **kwargs)  # type: ignore[arg-type]
    return [pipe.step(frame) for frame in scene.frames(seconds)]


def _marker(record: FrameRecord, marker_id: int) -> dict | None:
    return next((m for m in record.outputs["aruco"]["markers"] if m["id"] == marker_id), None)


def test_the_marker_stage_is_scheduled_by_its_own_value_and_carried_by_its_tracker(
    example_installed: Path,
) -> None:
    scene = _scene()
    records = _run(scene, 3.0)
    ran = [i for i, r in enumerate(records) if "aruco" in r.ran]
    assert all("aruco" in r.decisions for r in records)
    assert ran[0] == 0 and records[0].decisions["aruco"].g1_reason == "first frame"
    # priced, not run on every frame: a marker once read is carried (90 frames)
    assert 3 <= len(ran) < 0.5 * len(records), ran
    for i, record in enumerate(records):
        marker = _marker(record, 7)
        assert marker is not None, f"marker 7 lost on frame {i}"
        truth = scene.marker_box(7, record.t)
        assert truth is not None
        # read on the frames it ran (the corners' bounds: within 2 px), predicted on the others
        # (the moving marker's box follows it at 40 px/s within a few px)
        assert marker["measured"] == (i in ran)
        assert np.abs(np.array(marker["xyxy"]) - truth).max() < (2.5 if marker["measured"] else 6.0), (
            i,
            marker,
        )
    # the second marker enters at 1 s: found by the value of unread markers, within a second
    found = next(i for i, r in enumerate(records) if _marker(r, 3) is not None)
    assert 30 <= found <= 60, found
    decision = records[ran[1]].decisions["aruco"]
    assert decision.run and set(decision.terms) == {"markers", "unseen"} and decision.gain > decision.reward


def test_a_baseline_runs_the_stage_on_its_own_frames(example_installed: Path) -> None:
    records = _run(_scene(), 1.0, policy=IntervalPolicy(3))
    assert [i for i, r in enumerate(records) if "aruco" in r.ran] == list(range(0, 30, 3))
    assert all(r.ran == (["detector", "aruco"] if i % 3 == 0 else []) for i, r in enumerate(records))


def test_heedful_run_schedules_it_and_writes_its_outputs(
    example_installed: Path,
    truth_clip: Callable[..., Path],
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    import jsonschema

    import heedful.modules.registry as registry
    from heedful.cli import main
    from heedful.io.records import schema

    clip = truth_clip(_scene(), 1.5)
    build_pose = registry.build_pose  # the scene's truth pose module, unless none is asked for
    monkeypatch.setattr(
        registry, "build_pose", lambda name, **k: None if name == "none" else build_pose(name)
    )
    out = tmp_path / "run"
    assert (
        main(["run", "--source", str(clip), "--out", str(out), "--modules", "detector,aruco", "--quiet"]) == 0
    )
    lines = [json.loads(x) for x in (out / "frames.jsonl").read_text().splitlines()]
    validator = jsonschema.Draft202012Validator(schema())
    for line in lines:
        validator.validate(line)
        assert set(line["decisions"]) == {"detector", "aruco"} and line["poses"] == []
    assert "aruco" in lines[0]["ran"] and any("aruco" not in x["ran"] for x in lines)
    assert {m["id"] for m in lines[-1]["outputs"]["aruco"]["markers"]} == {3, 7}
    summary = json.loads((out / "summary.json").read_text())
    assert summary["modules"]["aruco"]["runs"] == sum("aruco" in x["ran"] for x in lines)
    assert summary["provenance"]["modules"]["aruco"]["backend"] == "opencv-aruco-4x4_50"
    assert "aruco opencv-aruco-4x4_50 on cpu" in capsys.readouterr().err
    results = list(heedful.track(clip, modules="detector,aruco", max_frames=10))  # the same from Python
    # live (file read as fast as possible): the first run's markers land a frame or more later
    assert {m["id"] for m in results[-1].to_dict()["outputs"]["aruco"]["markers"]} == {7}
    assert all(set(r.decisions) == {"detector", "aruco"} for r in results)
    assert main(["modules", "--pose", "none"]) == 0
    listed = capsys.readouterr().out
    assert "aruco" in listed and "heedful-aruco 0.1.0" in listed and "5 ms" in listed
    assert (
        main(["run", "--source", str(clip), "--out", str(tmp_path / "o2"), "--modules", "detector,markers"])
        == 2
    )
    assert "unknown module 'markers'" in capsys.readouterr().err and not (tmp_path / "o2").exists()


def test_a_stages_boxes_are_drawn_as_tracks_are() -> None:
    from heedful.io.annotate import annotate, output_boxes

    outputs = {"aruco": {"markers": [{"id": 7, "xyxy": [100.0, 80.0, 160.0, 140.0], "measured": False}]}}
    assert output_boxes(outputs) == [
        {"id": 7, "xyxy": [100.0, 80.0, 160.0, 140.0], "class": "aruco", "measured": False}
    ]
    assert output_boxes({"other": {"count": 3, "names": ["a"]}}) == []  # nothing box-like: nothing drawn
    image = np.full((240, 320, 3), 90, np.uint8)
    plain = annotate(image, [], [], [], [], [])
    drawn = annotate(image, [], [], [], [], [], outputs=outputs)
    changed = np.argwhere((plain != drawn).any(axis=2))
    assert len(changed)  # the box (dashed: an estimate) and its label, around the marker only
    assert changed[:, 1].min() >= 95 and changed[:, 1].max() <= 165 + 80 and changed[:, 0].max() <= 145
