"""Whole-body pose: MediaPipe Holistic (33 body + 468 face mesh + 2 x 21 hand) per person crop.

The crop is taken as in :mod:`heedful.modules.mediapipe_pose` (box padded by ``padding`` per
side, kept in the image, the surround beyond ``mask_margin`` greyed; landmarks mapped back to
image pixels), and the Holistic output is
written onto :data:`heedful.layouts.COCO_WHOLEBODY133` with the tables below:

* body 0-16: :data:`BODY_FROM_MEDIAPIPE33` (= ``MEDIAPIPE33_TO_COCO17``); confidence = the pose
  landmark's visibility.
* feet 17-22: :data:`FOOT_FROM_MEDIAPIPE33`. BlazePose has a heel (29 left, 30 right) and a "foot
  index" tip (31, 32), taken as the big toe; it has no small toe, so the small toes get confidence 0
  (placed on the big toe so the coordinates stay meaningful).
* face 23-90: the 68 iBUG-300W points from the 468-point mesh by :data:`FACE68_FROM_MESH468`;
  where two mesh indices are given the point is their mean. The table is the correspondence
  published in PeizhiYan/Mediapipe_2_Dlib_Landmarks (``mp2dlib.py``, 2024); it was checked here
  by drawing the 68 points on a frame of ``seated-webcam.mp4``: the jaw 0-16 runs from the image
  left (subject's right) over the chin to the image right, then brows 17-26, nose bridge 27-30
  and base 31-35, the image-left eye 36-41 and image-right eye 42-47, outer lips 48-59 and inner
  lips 60-67, the same order as iBUG-300W.
* hands 91-111 (left) and 112-132 (right): Holistic's 21 hand landmarks are already in the
  COCO-WholeBody hand order (wrist, thumb 1-4, forefinger 1-4, middle 1-4, ring 1-4, pinky 1-4).
  Holistic's ``left_hand_landmarks`` is the *subject's* left hand: in the expanded
  ``holistic_landmark_cpu.binarypb`` its ROI is built from pose landmarks 15/17/19 (left wrist,
  pinky, index). Checked on the squat video ``tfjs_pose_squats/pose_squats.mp4``: each hand's
  root lies 2-16 px from the same-side pose wrist and 47-312 px from the other one, and on a
  COCO-WholeBody image the right hand's root lies 5 px from the labelled right wrist. So left
  goes to 91-111 and right to 112-132, unswapped.

Confidence of face and hand points: MediaPipe gives no per-point score for them, so every point
of a part that Holistic produced gets :data:`PART_CONFIDENCE` (0.9) and every point of a part it
did not produce gets 0 (placed on the nose / the pose wrist). A keypoint MediaPipe did not produce
never has a confidence above 0.

``model_complexity``: only 1 is bundled in mediapipe 0.10.21 (see ``check_model_complexity``).
``static_image_mode=True`` by default for the reason given in :mod:`heedful.modules.mediapipe_pose`;
``per_track_instances`` keeps one tracking Holistic per track id (LRU).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from heedful.layouts import COCO_WHOLEBODY133, MEDIAPIPE33_TO_COCO17
from heedful.modules.base import mediapipe_files, require
from heedful.modules.mediapipe_pose import (
    MASK_MARGIN,
    CropRunner,
    TrackAwarePoseModule,
    check_model_complexity,
    landmark_visibility,
    landmarks_to_pixels,
)

#: COCO-WholeBody 0-16 <- MediaPipe-33 index.
BODY_FROM_MEDIAPIPE33: tuple[int, ...] = tuple(MEDIAPIPE33_TO_COCO17)
#: COCO-WholeBody 17-22 (left big toe, left small toe, left heel, right big toe, right small toe,
#: right heel) <- MediaPipe-33 index; None = not produced (confidence 0, placed on the big toe).
FOOT_FROM_MEDIAPIPE33: tuple[int | None, ...] = (31, None, 29, 32, None, 30)
#: COCO-WholeBody 23-90 (iBUG-300W 68 points, in order) <- one or two MediaPipe face-mesh indices
#: (the mean of two). Source: PeizhiYan/Mediapipe_2_Dlib_Landmarks ``mp2dlib.py``.
# fmt: off
FACE68_FROM_MESH468: tuple[tuple[int, ...], ...] = (
    # jaw 0-16, image left to right
    (127,), (234,), (93,), (132, 58), (58, 172), (136,), (150,), (176,), (152,), (400,), (379,),
    (365,), (397, 288), (361,), (323,), (454,), (356,),
    # brows 17-21 (image left), 22-26 (image right)
    (70,), (63,), (105,), (66,), (107,), (336,), (296,), (334,), (293,), (300,),
    # nose bridge 27-30, nose base 31-35
    (168, 6), (197, 195), (5,), (4,), (75,), (97,), (2,), (326,), (305,),
    # eyes 36-41 (image left), 42-47 (image right)
    (33,), (160,), (158,), (133,), (153,), (144,), (362,), (385,), (387,), (263,), (373,), (380,),
    # outer lips 48-59, inner lips 60-67
    (61,), (39,), (37,), (0,), (267,), (269,), (291,), (321,), (314,), (17,), (84,), (91,),
    (78,), (82,), (13,), (312,), (308,), (317,), (14,), (87,),
)
# fmt: on
#: The hand order is the same in MediaPipe and COCO-WholeBody.
HAND21_FROM_MEDIAPIPE21: tuple[int, ...] = tuple(range(21))
#: Confidence given to every face / hand point of a part Holistic produced.
PART_CONFIDENCE = 0.9

_FOOT = slice(17, 23)
_FACE = slice(23, 91)
_LEFT_HAND = slice(91, 112)
_RIGHT_HAND = slice(112, 133)
_FACE_A = np.array([idx[0] for idx in FACE68_FROM_MESH468], dtype=np.int64)
_FACE_B = np.array([idx[-1] for idx in FACE68_FROM_MESH468], dtype=np.int64)


def face68_from_mesh(mesh_xy: np.ndarray) -> np.ndarray:
    """(68, 2) iBUG-300W points from the (468 or 478, 2) face mesh, by :data:`FACE68_FROM_MESH468`."""
    mesh = np.asarray(mesh_xy, dtype=np.float64)
    if mesh.ndim != 2 or mesh.shape[0] < 468:
        raise ValueError(f"mesh_xy must have shape (468, 2) or (478, 2), got {mesh.shape}")
    return (mesh[_FACE_A] + mesh[_FACE_B]) / 2.0


def holistic_to_wholebody(
    pose_xy: np.ndarray | None,
    pose_vis: np.ndarray | None,
    face_xy: np.ndarray | None,
    left_hand_xy: np.ndarray | None,
    right_hand_xy: np.ndarray | None,
    fallback_xy: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Map Holistic parts (image pixels; None where not produced) onto COCO-WholeBody-133.

    ``fallback_xy`` (2,) is where points go when there is no pose at all (all confidence 0).
    """
    xy = np.tile(np.asarray(fallback_xy, dtype=np.float64).reshape(1, 2), (133, 1))
    conf = np.zeros(133)
    if pose_xy is None or pose_vis is None:
        return xy, conf
    body = np.asarray(BODY_FROM_MEDIAPIPE33)
    xy[:17], conf[:17] = pose_xy[body], pose_vis[body]
    for j, (src, proxy) in enumerate(zip(FOOT_FROM_MEDIAPIPE33, (31, 31, 29, 32, 32, 30), strict=True)):
        xy[17 + j] = pose_xy[proxy]
        conf[17 + j] = 0.0 if src is None else pose_vis[src]
    parts = ((_FACE, face_xy, 0), (_LEFT_HAND, left_hand_xy, 15), (_RIGHT_HAND, right_hand_xy, 16))
    for part, points, anchor in parts:
        if points is None:
            xy[part] = pose_xy[anchor]
        else:
            xy[part] = face68_from_mesh(points) if part is _FACE else points[list(HAND21_FROM_MEDIAPIPE21)]
            conf[part] = PART_CONFIDENCE
    return xy, np.clip(conf, 0.0, 1.0)


class MediaPipeWholeBody(TrackAwarePoseModule):
    """MediaPipe Holistic per person crop, reported as COCO-WholeBody-133."""

    name = "pose"
    backend = "mediapipe:holistic"

    def __init__(
        self,
        model_complexity: int = 1,
        padding: float = 0.2,
        mask_margin: float | None = MASK_MARGIN,
        static_image_mode: bool = True,
        refine_face_landmarks: bool = False,
        per_track_instances: bool = False,
        max_instances: int = 16,
        min_detection_confidence: float = 0.5,
        min_tracking_confidence: float = 0.5,
        prior_ms: float = 80.0,
        warmup: int = 1,
    ) -> None:
        super().__init__(prior_ms=prior_ms, warmup=warmup)
        self.layout = COCO_WHOLEBODY133
        self.model_complexity = check_model_complexity(model_complexity)
        require("mediapipe", "mediapipe")
        from mediapipe.python.solutions import holistic as mp_holistic

        def factory(static: bool) -> Any:
            return mp_holistic.Holistic(
                static_image_mode=static,
                model_complexity=self.model_complexity,
                smooth_landmarks=True,
                enable_segmentation=False,
                refine_face_landmarks=refine_face_landmarks,
                min_detection_confidence=min_detection_confidence,
                min_tracking_confidence=min_tracking_confidence,
            )

        self._runner = CropRunner(
            factory, padding, static_image_mode, per_track_instances, max_instances, mask_margin
        )
        self.last_parts: dict[str, bool] = {}
        self.model_files = mediapipe_files(
            "pose_detection/pose_detection.tflite",
            "pose_landmark/pose_landmark_full.tflite",
            "holistic_landmark/hand_recrop.tflite",
            "hand_landmark/hand_landmark_full.tflite",
            "face_detection/face_detection_short_range.tflite",
            "face_landmark/face_landmark_with_attention.tflite"
            if refine_face_landmarks
            else "face_landmark/face_landmark.tflite",
        )

    @property
    def padding(self) -> float:
        return self._runner.padding

    def _estimate_one(self, image: np.ndarray, box: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        result, origin, size = self._runner.process(image, box, self._next_track_id())
        b = np.asarray(box, dtype=np.float64).reshape(4)

        def pixels(name: str) -> np.ndarray | None:
            lms = None if result is None else getattr(result, name)
            return None if lms is None else landmarks_to_pixels(lms, origin, size)

        pose = None if result is None else result.pose_landmarks
        pose_xy = pixels("pose_landmarks")
        if pose_xy is not None and len(pose_xy) != 33:
            pose_xy = None
        face_xy, left_xy, right_xy = (
            pixels(n) for n in ("face_landmarks", "left_hand_landmarks", "right_hand_landmarks")
        )
        self.last_parts = {
            "body": pose_xy is not None,
            "face": face_xy is not None,
            "left_hand": left_xy is not None,
            "right_hand": right_xy is not None,
        }
        vis = None if pose_xy is None else landmark_visibility(pose)
        return holistic_to_wholebody(pose_xy, vis, face_xy, left_xy, right_xy, (b[:2] + b[2:]) / 2)

    @property
    def num_track_instances(self) -> int:
        """How many per-track tracking instances are alive."""
        return len(self._runner.tracks)

    def close(self) -> None:
        """Release every MediaPipe graph (the module cannot be used afterwards)."""
        self._runner.close()
