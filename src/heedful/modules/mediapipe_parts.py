"""Whole-body pose from three MediaPipe models, each on its own crop: ``body`` (MediaPipe Pose on the
person box), ``hands`` (MediaPipe Hands on a crop around each wrist, placed from the body's wrist,
index and pinky points) and ``face`` (Face Mesh on a crop around the head, placed from the body's
nose, eyes, ears and mouth), merged onto COCO-WholeBody-133 with Holistic's tables
(:func:`heedful.modules.mediapipe_holistic.holistic_to_wholebody`). All three ship in
``mediapipe==0.10.21``.

Why: Holistic places its hand and face crops itself and, on the COCO-WholeBody stills of the
shared data, found no hand at all (docs/pose_accuracy.json); a hand crop of its own size lets the
hand model see the hand at the scale it was trained for. The parts are functions of their own
(:class:`HandReader`, :class:`FaceReader`) so that each can be scheduled as its own stage.

Crops, in image pixels:

* a hand: the wrist ``w`` and the middle ``m`` of the index and pinky knuckles (MediaPipe-33 15/17/19
  left, 16/18/20 right); the palm vector ``d = m - w`` (at least a quarter of the forearm, elbow 13/14
  to wrist, when the hand points collapse); the crop is a square of side ``HAND_SCALE |d|`` centred at
  ``w + HAND_SHIFT d`` (the hand's middle: fingers reach about 2.2 ``|d|`` from the wrist). The crop
  comes from the subject's own wrist, so the hand it holds is that side's (MediaPipe's handedness
  label, which assumes a mirrored selfie image, is not needed); where both hands are in the crop
  (held together), the one whose wrist lies nearest the crop's wrist is taken. A wrist the body model does not see
  (visibility below ``MIN_VISIBILITY``) gets no crop: that hand is not produced. Where the body
  model finds no body at all (an arm reaching into the view, a close-up of hands), MediaPipe's own
  palm detector looks for up to two hands in the person box (squared), each assigned by
  MediaPipe's handedness, swapped (it assumes a mirrored selfie image).
* the face: centred at the mean of the nose, eyes and mouth corners it sees; a square of side
  ``FACE_SCALE`` times the face's width (the ears' distance, or 2.5 times the eyes' when an ear is
  hidden). No face point seen, no crop.

Confidence: MediaPipe gives no per-point score for hands and face; every point of a part produced
gets :data:`~heedful.modules.mediapipe_holistic.PART_CONFIDENCE`, as Holistic's do, and a part not
produced gets 0 (placed on the wrist / the nose).
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from heedful.layouts import COCO_WHOLEBODY133
from heedful.modules.base import PoseModule, mediapipe_files, require
from heedful.modules.mediapipe_holistic import PART_CONFIDENCE, holistic_to_wholebody
from heedful.modules.mediapipe_pose import MediaPipePose, TrackAwarePoseModule, landmarks_to_pixels
from heedful.types import Frame, Poses

HAND_SCALE = 4.0  # the hand crop's side over the palm vector's length: -1 to 3 |d| along it
HAND_SHIFT = 1.0  # the crop's centre along the palm vector, from the wrist
FACE_SCALE = 1.8  # the face crop's side over the face's width
MIN_VISIBILITY = 0.3  # a body point the crops are placed from must be seen at least this well
MIN_CROP_PX = 24  # smaller crops are not run (the hand and face models' input is 224 / 192 px)
_HAND = {"left": (15, 17, 19, 13), "right": (16, 18, 20, 14)}  # wrist, pinky, index, elbow
_FACE_CENTRE = (0, 2, 5, 9, 10)  # nose, eyes, mouth corners
_EARS, _EYES = (7, 8), (2, 5)


def hand_box(body_xy: np.ndarray, body_vis: np.ndarray, side: str) -> np.ndarray | None:
    """(4,) xyxy of the crop around the subject's ``side`` hand, from the 33 body landmarks (None:
    the wrist is not seen)."""
    wrist, pinky, index, elbow = _HAND[side]
    if body_vis[wrist] < MIN_VISIBILITY:
        return None
    w = body_xy[wrist]
    d = (body_xy[pinky] + body_xy[index]) / 2.0 - w
    forearm = float(np.linalg.norm(w - body_xy[elbow]))
    length = float(np.linalg.norm(d))
    if length < 0.25 * forearm:  # the hand points collapsed onto the wrist: along the forearm
        d = (w - body_xy[elbow]) * 0.25 if forearm > 0 else d
        length = float(np.linalg.norm(d))
    half = 0.5 * max(HAND_SCALE * length, MIN_CROP_PX)
    centre = w + HAND_SHIFT * d
    return np.array([centre[0] - half, centre[1] - half, centre[0] + half, centre[1] + half])


def face_box(body_xy: np.ndarray, body_vis: np.ndarray) -> np.ndarray | None:
    """(4,) xyxy of the crop around the head, from the 33 body landmarks (None: no face point seen)."""
    seen = [i for i in _FACE_CENTRE if body_vis[i] >= MIN_VISIBILITY]
    if not seen:
        return None
    centre = body_xy[seen].mean(axis=0)
    if min(body_vis[list(_EARS)]) >= MIN_VISIBILITY:
        width = float(np.linalg.norm(body_xy[_EARS[0]] - body_xy[_EARS[1]]))
    else:
        width = 2.5 * float(np.linalg.norm(body_xy[_EYES[0]] - body_xy[_EYES[1]]))
    half = 0.5 * max(FACE_SCALE * width, MIN_CROP_PX)
    return np.array([centre[0] - half, centre[1] - half, centre[0] + half, centre[1] + half])


def _crop(image: np.ndarray, box: np.ndarray) -> tuple[np.ndarray, tuple[int, int], tuple[int, int]] | None:
    """The square crop ``box`` of ``image`` (the part outside the image padded grey, so that the
    model sees the part at the crop's scale), its origin and size; None when too small."""
    height, width = image.shape[:2]
    x0, y0 = int(np.floor(box[0])), int(np.floor(box[1]))
    side = int(np.ceil(max(box[2] - box[0], box[3] - box[1])))
    if side < MIN_CROP_PX:
        return None
    out = np.full((side, side, 3), 128, np.uint8)
    sx0, sy0 = max(x0, 0), max(y0, 0)
    sx1, sy1 = min(x0 + side, width), min(y0 + side, height)
    if sx1 - sx0 < 2 or sy1 - sy0 < 2:
        return None
    out[sy0 - y0 : sy1 - y0, sx0 - x0 : sx1 - x0] = image[sy0:sy1, sx0:sx1]
    return out, (x0, y0), (side, side)


def _on_crop(
    model: Any, image: np.ndarray, box: np.ndarray
) -> tuple[Any, tuple[int, int], tuple[int, int]] | None:
    """``model.process`` on the square crop ``box`` of ``image`` (:func:`_crop`): its result, the
    crop's origin and size; None when the crop is too small."""
    crop = _crop(image, box)
    if crop is None:
        return None
    pixels, origin, size = crop
    return model.process(pixels), origin, size


class HandReader:
    """MediaPipe Hands on one crop: (21, 2) image pixels of the hand found (None: none), or with
    ``max_hands=2`` (:meth:`both`) the subject's left and right hands of a crop holding both."""

    def __init__(self, min_detection_confidence: float = 0.5, max_hands: int = 1) -> None:
        require("mediapipe", "mediapipe")
        from mediapipe.python.solutions import hands as mp_hands

        self._model = mp_hands.Hands(
            static_image_mode=True,
            max_num_hands=max_hands,
            model_complexity=1,
            min_detection_confidence=min_detection_confidence,
        )
        self.model_files = mediapipe_files(
            "palm_detection/palm_detection_full.tflite", "hand_landmark/hand_landmark_full.tflite"
        )

    def __call__(
        self, image: np.ndarray, box: np.ndarray, near: np.ndarray | None = None
    ) -> np.ndarray | None:
        """The hand in ``box``; with ``near`` (the wrist the crop was placed from) and several
        hands in the crop (hands held together), the one whose wrist is nearest to it."""
        run = _on_crop(self._model, image, box)
        if run is None:
            return None
        result, origin, size = run
        if not result.multi_hand_landmarks:
            return None
        hands = [landmarks_to_pixels(lms, origin, size) for lms in result.multi_hand_landmarks]
        if near is None:
            return hands[0]
        return min(hands, key=lambda xy: float(np.linalg.norm(xy[0] - near)))

    def both(self, image: np.ndarray, box: np.ndarray) -> dict[str, np.ndarray | None]:
        """The hands MediaPipe's palm detector finds in ``box`` (no body needed), by the subject's
        side. MediaPipe labels handedness as if the image were a mirrored selfie; a camera's image
        is not mirrored, so its "Left" is the subject's right hand."""
        out: dict[str, np.ndarray | None] = {"left": None, "right": None}
        run = _on_crop(self._model, image, box)
        if run is None:
            return out
        result, origin, size = run
        for landmarks, handed in zip(result.multi_hand_landmarks or [], result.multi_handedness or []):
            side = "right" if handed.classification[0].label == "Left" else "left"
            if out[side] is None:
                out[side] = landmarks_to_pixels(landmarks, origin, size)
        return out

    def close(self) -> None:
        self._model.close()


class FaceReader:
    """Face Mesh on one face crop: (468, 2) image pixels, or None when no face is found."""

    def __init__(self, min_detection_confidence: float = 0.5) -> None:
        require("mediapipe", "mediapipe")
        from mediapipe.python.solutions import face_mesh as mp_face_mesh

        self._model = mp_face_mesh.FaceMesh(
            static_image_mode=True,
            max_num_faces=1,
            refine_landmarks=False,
            min_detection_confidence=min_detection_confidence,
        )
        self.model_files = mediapipe_files(
            "face_detection/face_detection_short_range.tflite", "face_landmark/face_landmark.tflite"
        )

    def __call__(self, image: np.ndarray, box: np.ndarray) -> np.ndarray | None:
        run = _on_crop(self._model, image, box)
        if run is None:
            return None
        result, origin, size = run
        if not result.multi_face_landmarks:
            return None
        return landmarks_to_pixels(result.multi_face_landmarks[0], origin, size)

    def close(self) -> None:
        self._model.close()


def find_hands(
    reader: HandReader, image: np.ndarray, box: np.ndarray, body: tuple[np.ndarray, np.ndarray] | None
) -> dict[str, np.ndarray | None]:
    """A person's hands by the subject's side, (21, 2) image pixels each (None: not found): on a
    crop around each wrist the body's 33 landmarks ``body`` (xy, visibility) see, the hand nearest
    that wrist; with no body (None, or nothing visible: an arm reaching in, a close-up), MediaPipe's
    palm detector on the person ``box`` squared. ``reader`` takes two hands at most."""
    if body is not None and bool(body[1].any()):
        hands: dict[str, np.ndarray | None] = {}
        for side in ("left", "right"):
            crop = hand_box(body[0], body[1], side)
            hands[side] = None if crop is None else reader(image, crop, body[0][_HAND[side][0]])
        return hands
    side_px = max(box[2] - box[0], box[3] - box[1])
    centre = (box[:2] + box[2:]) / 2
    return reader.both(image, np.concatenate([centre - side_px / 2, centre + side_px / 2]))


class MediaPipeParts(TrackAwarePoseModule):
    """``body`` + ``hands`` + ``face`` per person crop (module docstring), as COCO-WholeBody-133.
    ``last_part_ms`` holds each part's time on the last crop, ``last_parts`` which were produced."""

    name = "pose"
    backend = "mediapipe:pose+hands+face_mesh"

    def __init__(self, prior_ms: float = 90.0, warmup: int = 1) -> None:
        super().__init__(prior_ms=prior_ms, warmup=warmup)
        self.layout = COCO_WHOLEBODY133
        self.body = MediaPipePose(layout="mediapipe33")
        self.hands = HandReader(max_hands=2)  # static: one reader for the wrist crops and the box
        self.face = FaceReader()
        self.model_files = (*self.body.model_files, *self.hands.model_files, *self.face.model_files)
        self.last_parts: dict[str, bool] = {}
        self.last_part_ms: dict[str, float] = {}

    def _estimate_one(self, image: np.ndarray, box: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        b = np.asarray(box, dtype=np.float64).reshape(4)
        t0 = time.perf_counter()
        body_xy, body_vis = self.body.estimate_33(image, b, self._next_track_id())
        t1 = time.perf_counter()
        found = bool(body_vis.any())
        face = None
        hands = find_hands(self.hands, image, b, (body_xy, body_vis))
        t2 = time.perf_counter()
        if found:
            crop = face_box(body_xy, body_vis)
            face = None if crop is None else self.face(image, crop)
        t3 = time.perf_counter()
        self.last_part_ms = {"body": 1e3 * (t1 - t0), "hands": 1e3 * (t2 - t1), "face": 1e3 * (t3 - t2)}
        self.last_parts = {
            "body": found,
            "face": face is not None,
            "left_hand": hands["left"] is not None,
            "right_hand": hands["right"] is not None,
        }
        xy, conf = holistic_to_wholebody(
            body_xy if found else None,
            body_vis if found else None,
            face,
            hands["left"],
            hands["right"],
            (b[:2] + b[2:]) / 2,
        )
        if not found:  # hands without a body: holistic_to_wholebody keeps parts only with one
            for side, part in (("left", slice(91, 112)), ("right", slice(112, 133))):
                points = hands[side]
                if points is not None:
                    xy[part], conf[part] = points, PART_CONFIDENCE
        return xy, conf

    def close(self) -> None:
        self.body.close()
        self.hands.close()
        self.face.close()


# -- the parts as modules of their own (the ``hands`` and ``face`` stages) ---------------------------
class _PartModule(PoseModule):
    """A part of the whole body, run per person on the crop(s) its body points place: called as
    ``module(frame, person_boxes, track_ids, body_xy, body_vis)`` with each person's 33 carried body
    landmarks (``body_xy`` (n, 33, 2), ``body_vis`` (n, 33); rows of zero visibility, or None: no
    body known for that person)."""

    def __call__(  # type: ignore[override]
        self,
        frame: Frame,
        boxes: np.ndarray,
        track_ids: np.ndarray | None = None,
        body_xy: np.ndarray | None = None,
        body_vis: np.ndarray | None = None,
    ) -> Poses:
        boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
        n, k = len(boxes), self.layout.num_keypoints
        xy, conf = np.zeros((n, k, 2)), np.zeros((n, k))
        self.last_crop_ms = []
        for i, box in enumerate(boxes):
            start = time.perf_counter()
            points = None if body_xy is None or body_vis is None else (body_xy[i], body_vis[i])
            xy[i], conf[i] = self._part(frame.image, box, points)
            ms = (time.perf_counter() - start) * 1000.0
            self.last_crop_ms.append(ms)
            self.cost.observe(ms)
        ids = np.full(n, -1) if track_ids is None else np.asarray(track_ids)
        return Poses(xy, np.clip(conf, 0.0, 1.0), self.layout, box=boxes, track_id=ids)

    def _estimate_one(self, image: np.ndarray, box: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return self._part(image, box, None)

    def _part(
        self, image: np.ndarray, box: np.ndarray, body: tuple[np.ndarray, np.ndarray] | None
    ) -> tuple[np.ndarray, np.ndarray]:
        raise NotImplementedError


class MediaPipeHands(_PartModule):
    """Both hands of a person (COCO-WholeBody's 42 hand points, subject's left first): MediaPipe
    Hands on a crop around each wrist the body sees; with no body known, MediaPipe's palm detector
    on the person box (module docstring). A hand not found: confidence 0, on its wrist (or the box's
    centre)."""

    name = "hands"
    backend = "mediapipe:hands"

    def __init__(self, prior_ms: float = 30.0, warmup: int = 1) -> None:
        super().__init__(prior_ms=prior_ms, warmup=warmup)
        from heedful.layouts import WHOLEBODY_HANDS42

        self.layout = WHOLEBODY_HANDS42
        self.reader = HandReader(max_hands=2)  # static: one reader for the wrist crops and the box
        self.model_files = self.reader.model_files

    def _part(
        self, image: np.ndarray, box: np.ndarray, body: tuple[np.ndarray, np.ndarray] | None
    ) -> tuple[np.ndarray, np.ndarray]:
        centre = (box[:2] + box[2:]) / 2
        known = body is not None and bool(body[1].any())
        hands = find_hands(self.reader, image, box, body)
        xy, conf = np.zeros((42, 2)), np.zeros(42)
        for j, (side, wrist) in enumerate((("left", 15), ("right", 16))):
            rows = slice(21 * j, 21 * (j + 1))
            points = hands[side]
            if points is not None:
                xy[rows], conf[rows] = points, PART_CONFIDENCE
            else:
                xy[rows] = body[0][wrist] if known and body is not None else centre
        return xy, conf

    def close(self) -> None:
        self.reader.close()


class MediaPipeFace(_PartModule):
    """A person's face (COCO-WholeBody's 68 face points): Face Mesh on a crop around the head the
    body sees; with no body known, on the square at the top of the person box. Not found:
    confidence 0, on the nose (or the box's top centre)."""

    name = "face"
    backend = "mediapipe:face_mesh"

    def __init__(self, prior_ms: float = 25.0, warmup: int = 1) -> None:
        super().__init__(prior_ms=prior_ms, warmup=warmup)
        from heedful.layouts import WHOLEBODY_FACE68
        from heedful.modules.mediapipe_holistic import face68_from_mesh

        self.layout = WHOLEBODY_FACE68
        self.reader = FaceReader()
        self.model_files = self.reader.model_files
        self._to68 = face68_from_mesh

    def _part(
        self, image: np.ndarray, box: np.ndarray, body: tuple[np.ndarray, np.ndarray] | None
    ) -> tuple[np.ndarray, np.ndarray]:
        known = body is not None and bool(body[1].any())
        if known:
            assert body is not None
            crop = face_box(body[0], body[1])
            anchor = body[0][0]
        else:
            w = box[2] - box[0]
            crop = np.array([box[0], box[1], box[0] + w, box[1] + w])  # the top square
            anchor = np.array([(box[0] + box[2]) / 2, box[1] + w / 2])
        mesh = None if crop is None else self.reader(image, crop)
        if mesh is None:
            return np.tile(anchor, (68, 1)), np.zeros(68)
        return self._to68(mesh), np.full(68, PART_CONFIDENCE)

    def close(self) -> None:
        self.reader.close()
