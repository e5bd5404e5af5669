"""What skill training and execution read from the forklift: places, entities, pose channels.

Entities. The symbolic entities of a forklift scene are its pallets (label
:data:`PALLET_LABEL`) and its *places* (label :data:`PLACE_LABEL`): every storage location,
every truck slot and the site of every pallet, ``site_<pallet id>``. A place is static; its
pose is the pallet frame ``P`` of a pallet standing exactly there, at the height of its
support (0 on the ground, the bed top on a truck). The site of a pallet is where the scene
puts the pallet at its start, unless the scene has a storage location named
``site_<pallet id>``, which then defines the site (yard scenes in which a pallet starts
away from its own site, :func:`with_site_locations`).

Demonstration channels (world frame ``W``, one row per control period) in the layout of
:class:`bop_core.training.TrainingConfig`:

- :data:`EE_CHANNEL` ``"ee_pose"`` (T, 7): the fork-tip frame ``F`` (unshifted, at the
  tine tips, including the mast tilt as pitch) as ``x, y, z`` (m) and the unit quaternion
  ``qx, qy, qz, qw``;
- ``pose.<entity>`` (T, 7) for every pallet (its frame ``P``) and every place (constant).

``metadata["entities"]`` lists the entities a skill acted on, in a fixed order per skill
(:data:`ENTITY_ORDER`): ``navigate`` ``[target place, source place]``, ``load_pallet``
``[pallet, place it stood at]``, ``unload_pallet`` ``[pallet, place it was set down at]``.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial.transform import Rotation

from bop_core.geometry import Pose
from bop_forklift_adapt.sim.planar import se3_matrix
from bop_forklift_adapt.world import PlanarPose, SceneSpec, StorageLocation

EE_CHANNEL = "ee_pose"
POSE_PREFIX = "pose."
PALLET_LABEL = "pallet"
PLACE_LABEL = "place"
WORLD_FRAME = "world"
SITE_PREFIX = "site_"
#: Skill name -> what each position of ``metadata["entities"]`` is.
ENTITY_ORDER: dict[str, tuple[str, str]] = {
    "navigate": ("target_place", "source_place"),
    "load_pallet": ("pallet", "place"),
    "unload_pallet": ("pallet", "place"),
}


def pose_channel(entity: str) -> str:
    """Observation channel of an entity's pose, ``pose.<entity>``."""
    return POSE_PREFIX + entity


def site_id(pallet_id: str) -> str:
    """The place name of a pallet's own site."""
    return SITE_PREFIX + pallet_id


def scene_places(scene: SceneSpec) -> dict[str, PlanarPose]:
    """Place id -> the pallet frame of a pallet standing there (world, ground plane).

    Sites first (``site_<id>`` at the pallet's start pose), then storage locations (a
    location named ``site_<id>`` overrides that site), then truck slots."""
    places = {site_id(p.id): p.pose for p in scene.pallets}
    places.update({loc.id: loc.pose for loc in scene.locations})
    for truck in scene.trucks:
        for index, slot in enumerate(truck.slot_ids()):
            places[slot] = truck.slot_pose(index)
    return places


def place_heights(scene: SceneSpec) -> dict[str, float]:
    """Place id -> height (m) of the support a pallet stands on there."""
    heights = dict.fromkeys(scene_places(scene), 0.0)
    for truck in scene.trucks:
        for slot in truck.slot_ids():
            heights[slot] = truck.bed_height
    return heights


def place_matrices(scene: SceneSpec) -> dict[str, np.ndarray]:
    """Place id -> ``T_W_place`` (4, 4): the pallet frame at the support height."""
    heights = place_heights(scene)
    return {name: se3_matrix(pose.x, pose.y, pose.theta, heights[name])
            for name, pose in scene_places(scene).items()}


def with_site_locations(scene: SceneSpec) -> SceneSpec:
    """``scene`` with every pallet site that is not yet a storage location added as one
    (same pose), so a pallet can be set down at any site and the sites stay where they
    are when the pallets move."""
    known = {loc.id for loc in scene.locations}
    extra = tuple(StorageLocation(id=site_id(p.id), pose=p.pose) for p in scene.pallets
                  if site_id(p.id) not in known)
    return scene.model_copy(update={"locations": scene.locations + extra}) if extra else scene


def entity_labels(scene: SceneSpec) -> dict[str, str]:
    """Entity name -> perception label for every pallet and every place of ``scene``."""
    labels = {p.id: PALLET_LABEL for p in scene.pallets}
    labels.update(dict.fromkeys(scene_places(scene), PLACE_LABEL))
    return labels


def pose_rows(matrices: np.ndarray) -> np.ndarray:
    """``(T, 7)`` rows ``x, y, z, qx, qy, qz, qw`` of a stack of homogeneous ``(T, 4, 4)``.

    The quaternion sign is chosen with ``qw >= 0`` (``q`` and ``-q`` are the same rotation;
    training and the oracle turn rows back into rotation matrices)."""
    stack = np.asarray(matrices, dtype=float).reshape(-1, 4, 4)
    quats = Rotation.from_matrix(stack[:, :3, :3]).as_quat()
    quats[quats[:, 3] < 0] *= -1.0
    return np.concatenate([stack[:, :3, 3], quats], axis=1)


def pose_row(matrix: np.ndarray) -> np.ndarray:
    """``(7,)`` row of one homogeneous (4, 4) (:func:`pose_rows`)."""
    return pose_rows(np.asarray(matrix, dtype=float)[None])[0]


def pose_of_row(row: np.ndarray) -> Pose:
    """A core :class:`Pose` from a ``(7,)`` row."""
    values = np.asarray(row, dtype=float)
    return Pose(position=tuple(values[:3]), quaternion=tuple(values[3:7]))


def planar_distance(a: np.ndarray, b: np.ndarray) -> float:
    """Horizontal distance (m) between the origins of two (4, 4) poses."""
    return math.hypot(float(a[0, 3] - b[0, 3]), float(a[1, 3] - b[1, 3]))
