"""The oracle phi: minimal entity sets, ego-centric observations, active action dims.

Paper section 4.3.3 (eqs. 21-22) and 5.2.3 (complementary skills).

- :func:`operator_entities` is eq. 21: the parameters (and constants) that appear in an
  operator's preconditions or effects.
- :func:`build_layout` fixes, once per operator, how an observation vector is laid out:
  for every entity ``e`` its offset ``p_e - p_ee`` (eq. 22); for unary operators also the
  full relative transform ``T_ee^-1 T_e`` (translation and rotation). It also records which
  action dimensions the operator's demonstrations use (the others are held at zero).
- :func:`residual_layout` keeps only the dimensions a complementary skill adds to a base
  skill (section 5.2.3).
- :func:`build_observation` computes the vector from poses, resolving symbolic entities to
  tracks through the grounding bijection rho (section 4.1.2).

Frames and units. Poses are ``T_W_x`` in one world frame ``W`` (positions in metres).
Component ``offset`` is ``p_e - p_ee`` with world axes (eq. 22, metres);
``relative_translation`` is the same vector in the end-effector axes,
``R_ee^T (p_e - p_ee)`` (metres); ``relative_rotation`` encodes ``R_ee^T R_e``: ``6d`` is its
first two columns (continuous; Zhou et al. 2019), ``quaternion`` is x-y-z-w with ``w >= 0``,
``rotvec`` the rotation vector in radians.

The layout is saved with the policy (:meth:`ObservationLayout.save`) and its
:attr:`~ObservationLayout.fingerprint` (SHA-256 of the canonical JSON of
``model_dump(mode="json")``, the same hash :mod:`bop_core.skills.serialization` uses) is
checked wherever observations are built for a stored policy.
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator
from scipy.spatial.transform import Rotation

from bop_core.augmentation import se3_matrix
from bop_core.errors import BopError, GeometryError, InputFormatError
from bop_core.geometry import Pose, PoseEstimate
from bop_core.planning.model import Action

RotationEncoding = Literal["6d", "quaternion", "rotvec"]
Component = Literal["offset", "relative_translation", "relative_rotation"]

POSITION_AXES: tuple[str, ...] = ("x", "y", "z")
ROTATION_AXES: dict[str, tuple[str, ...]] = {
    "6d": ("r00", "r10", "r20", "r01", "r11", "r21"),
    "quaternion": ("qx", "qy", "qz", "qw"),
    "rotvec": ("rx", "ry", "rz"),
}
LAYOUT_FORMAT_VERSION = 1
#: Layout fields of anchored actions, left out of the fingerprint of an unanchored layout.
ANCHOR_FIELDS = ("action_anchor", "anchor_pose_dims", "anchor_height_dim", "height_anchor",
                 "held_entity")
#: Layout fields added later, left out of the fingerprint while they hold their default
#: (so layouts saved before they existed keep their fingerprint).
OPTIONAL_FIELDS = {"reference_level": None, "anchor_x_absolute": False,
                   "anchor_relative_pose": False, "anchor_stop_line": False,
                   "anchor_hold_pose": False, "anchor_x_range": None, "anchor_line": None,
                   "anchor_stop": None, "anchor_stop_range": None, "phase_anchors": []}
#: :class:`PhaseAnchor` fields added later, left out of each phase's entry in the
#: fingerprint while they hold their default.
PHASE_OPTIONAL_FIELDS = {"anchor_hold_pose": False, "anchor_x_range": None,
                         "anchor_line": None, "anchor_stop": None, "anchor_stop_range": None}


class PhaseAnchor(BaseModel):
    """How one phase of an automaton acts: the entity its planar target is expressed in
    (:mod:`bop_core.skills.anchored`; ``None`` in an unanchored layout), the entity it
    steers while holding one, the entity its height is measured from, and the platform
    reference level of its actions (:mod:`bop_core.reference_levels`; a goal level keeps
    the absolute anchored ``x``), whether its lateral and heading entries are changes
    (``anchor_relative_pose``), whether the executor holds them where the previous
    phase left the target (``anchor_hold_pose``), the anchored ``x`` range the
    demonstrations kept the controlled frame in (``anchor_x_range``) and the line its
    lateral and heading targets steer to (``anchor_line``), where its line drive
    stops (``anchor_stop``) and the range of how far its demonstrations went in their
    first direction (``anchor_stop_range``)."""

    model_config = ConfigDict(frozen=True)
    action_anchor: str | None = None
    held_entity: str | None = None
    height_anchor: str | None = None
    reference_level: str | None = None
    anchor_x_absolute: bool = False
    anchor_relative_pose: bool = False
    anchor_hold_pose: bool = False
    anchor_x_range: tuple[float, float] | None = None
    anchor_line: tuple[float, float] | None = None
    anchor_stop: float | None = None
    anchor_stop_range: tuple[float, float] | None = None

    @property
    def is_plain(self) -> bool:
        """A phase that sends plain control references in an anchored layout (no anchor,
        held entity or height anchor; e.g. a complementary skill's residual lead-in)."""
        return self.action_anchor is None and self.held_entity is None and \
            self.height_anchor is None and not self.anchor_x_absolute


def canonical_layout_data(data: dict[str, Any]) -> dict[str, Any]:
    """A layout's JSON dict as it is fingerprinted: without the anchor fields when it has
    no action anchor and without :data:`OPTIONAL_FIELDS` at their defaults (so layouts
    saved before those fields existed keep their fingerprint)."""
    out = dict(data)
    if out.get("action_anchor") is None:
        for key in ANCHOR_FIELDS:
            out.pop(key, None)
    for key, default in OPTIONAL_FIELDS.items():
        if key in out and out[key] == default:
            out.pop(key)
    if out.get("phase_anchors"):
        out["phase_anchors"] = [
            {k: v for k, v in phase.items()
             if not (k in PHASE_OPTIONAL_FIELDS and v == PHASE_OPTIONAL_FIELDS[k])}
            for phase in out["phase_anchors"]]
    return out


class OracleError(BopError):
    """The oracle cannot build what was asked: unknown entity, bad binding, layout mismatch."""


def component_axes(component: Component, encoding: RotationEncoding) -> tuple[str, ...]:
    """The canonical axis names of a component, in the order they are computed."""
    return ROTATION_AXES[encoding] if component == "relative_rotation" else POSITION_AXES


class ObservationField(BaseModel):
    """One named block of the observation vector, ``observation[start:stop]``.

    ``entity`` is the operator parameter (``"?x1"``) or domain constant it describes;
    ``axes`` the subset (in canonical order) of the component's axes it holds.
    """

    model_config = ConfigDict(frozen=True)
    name: str
    entity: str
    component: Component
    axes: tuple[str, ...] = Field(min_length=1)
    start: int = Field(ge=0)
    stop: int = Field(ge=1)

    @model_validator(mode="after")
    def _check_slice(self) -> ObservationField:
        if self.stop - self.start != len(self.axes):
            raise ValueError(f"field {self.name!r}: slice [{self.start}, {self.stop}) does not "
                             f"hold its {len(self.axes)} axes")
        return self

    @property
    def slice(self) -> slice:
        return slice(self.start, self.stop)


class ObservationLayout(BaseModel):
    """How the observation and action vectors of one operator's policy are laid out."""

    model_config = ConfigDict(frozen=True)
    format_version: int = LAYOUT_FORMAT_VERSION
    operator: str
    parameters: tuple[str, ...] = ()
    entities: tuple[str, ...] = ()
    unary: bool = False
    rotation_encoding: RotationEncoding = "6d"
    fields: tuple[ObservationField, ...] = ()
    observation_size: int = Field(ge=0)
    action_size: int = Field(ge=1)
    active_action_dims: tuple[int, ...] = ()
    action_names: tuple[str, ...] = ()
    complementary_to: str | None = None
    base_fingerprint: str | None = None
    #: The entity whose frame the policy's planar target is expressed in
    #: (:mod:`bop_core.skills.anchored`); ``None``: actions in the end-effector frame.
    action_anchor: str | None = None
    #: The action dims ``(x, y, yaw)`` of that planar target (with ``action_anchor``).
    anchor_pose_dims: tuple[int, ...] = ()
    #: The action dim holding a height change, encoded above ``height_anchor``.
    anchor_height_dim: int | None = None
    height_anchor: str | None = None
    #: The entity on the end effector whose target the planar action gives (or ``None``).
    held_entity: str | None = None
    #: The anchored x entry is the target's absolute ``x_A`` (a goal), not an advance.
    anchor_x_absolute: bool = False
    #: The anchored lateral and heading entries are changes from the controlled frame's
    #: current ``y_A`` and heading, not absolute (a phase that holds its line, e.g. a
    #: retract out of a pallet's pockets).
    anchor_relative_pose: bool = False
    #: The policy also predicts the anchored ``x`` where the straight motion under way ends
    #: (its last entry), and the executor never advances past it
    #: (:mod:`bop_core.skills.anchored`, "Stop line").
    anchor_stop_line: bool = False
    #: The executor holds the lateral and heading target where the previous phase left it
    #: (the demonstrations keep them constant within the phase; :mod:`bop_core.skills.
    #: anchored`, "Held line"); the policy's lateral and heading entries are ignored.
    anchor_hold_pose: bool = False
    #: ``(low, high)`` (m): the anchored ``x`` of the controlled frame stayed in this range
    #: in every demonstration; the executor never advances it out of the range (a fork
    #: insertion never goes deeper into the pallet than any operator's did).
    anchor_x_range: tuple[float, float] | None = None
    #: ``(y_A, heading_A)`` (m, rad): the line the demonstrations' lateral and heading
    #: targets held, each demonstration its own (the operator's estimate error), averaged
    #: over them; the executor steers to it and ignores the policy's lateral and heading
    #: entries (:mod:`bop_core.skills.anchored`, "Demonstrated line").
    anchor_line: tuple[float, float] | None = None
    #: The anchored ``x`` (m) where the demonstrations' line drive stopped, one place in
    #: each, averaged over them; replaces the policy's stop line (with
    #: ``anchor_stop_line``; "Demonstrated line").
    anchor_stop: float | None = None
    #: ``(low, high)`` (m): how far, in the anchored ``x``, each demonstration's line
    #: drive went in its first direction, over them (with ``anchor_stop_line``); until the
    #: controlled frame first reaches this range the executor keeps the policy's stop line
    #: inside it (a fork insertion does not stop short of the shallowest operator's;
    #: :mod:`bop_core.skills.anchored`, "First stop").
    anchor_stop_range: tuple[float, float] | None = None
    #: The platform's reference level the actions are at (``Demonstration.metadata
    #: ["reference_level"]``, e.g. the forklift's ``"navigation"``: a goal for its
    #: navigation module); ``None``: the platform's default control reference.
    reference_level: str | None = None
    #: Per automaton phase, its own anchoring (empty: every phase uses the fields above).
    phase_anchors: tuple[PhaseAnchor, ...] = ()

    @model_validator(mode="after")
    def _check_consistency(self) -> ObservationLayout:
        position = 0
        for f in self.fields:
            if f.start != position:
                raise ValueError(f"field {f.name!r} starts at {f.start}, expected {position} "
                                 "(fields must be contiguous and in order)")
            if f.entity not in self.entities:
                raise ValueError(f"field {f.name!r} describes {f.entity!r}, which is not among "
                                 f"the operator's entities {self.entities}")
            allowed = component_axes(f.component, self.rotation_encoding)
            if [a for a in allowed if a in f.axes] != list(f.axes):
                raise ValueError(f"field {f.name!r}: axes {f.axes} must be distinct members of "
                                 f"{allowed}, in that order")
            position = f.stop
        if position != self.observation_size:
            raise ValueError(f"fields cover {position} dims but observation_size is "
                             f"{self.observation_size}")
        dims = self.active_action_dims
        if list(dims) != sorted(set(dims)) or any(not 0 <= d < self.action_size for d in dims):
            raise ValueError(f"active_action_dims {dims} must be sorted, distinct and in "
                             f"[0, {self.action_size})")
        if not dims:
            raise ValueError("active_action_dims must not be empty")
        if self.action_anchor is not None:
            if self.action_anchor not in self.entities:
                raise ValueError(f"action_anchor {self.action_anchor!r} is not one of the "
                                 f"entities {self.entities}")
            if len(self.anchor_pose_dims) != 3 or \
                    not set(self.anchor_pose_dims) <= set(self.active_action_dims):
                raise ValueError(f"anchor_pose_dims {self.anchor_pose_dims} must be three "
                                 f"active action dims (active {self.active_action_dims})")
        if self.anchor_height_dim is not None and (
                self.action_anchor is None or self.height_anchor not in self.entities
                or self.anchor_height_dim not in self.active_action_dims
                or self.anchor_height_dim in self.anchor_pose_dims):
            raise ValueError(f"anchor_height_dim {self.anchor_height_dim} needs an action "
                             "anchor, a height_anchor among the entities and an active, "
                             "non-pose action dim")
        if self.held_entity is not None and (self.action_anchor is None or self.held_entity
                                             not in self.entities
                                             or self.held_entity == self.action_anchor):
            raise ValueError(f"held_entity {self.held_entity!r} needs an action anchor and "
                             "must be another of the entities")
        for k, phase in enumerate(self.phase_anchors):
            named = (phase.action_anchor, phase.held_entity, phase.height_anchor)
            anchored = self.action_anchor is not None
            if anchored and phase.is_plain:
                continue  # a phase of plain control references (PhaseAnchor.is_plain)
            if (phase.action_anchor is not None) != anchored or \
                    any(e is not None and e not in self.entities for e in named) or \
                    (phase.height_anchor is None) != (self.anchor_height_dim is None) or \
                    (phase.anchor_x_absolute and not anchored):
                raise ValueError(f"phase_anchors[{k}] {phase.model_dump()}: a phase is "
                                 "anchored exactly when the layout is (or plain: no anchor "
                                 f"at all), names entities among {self.entities} and has a "
                                 "height anchor exactly when anchor_height_dim is set")
        if self.anchor_x_absolute and self.action_anchor is None:
            raise ValueError("anchor_x_absolute needs an action anchor")
        if self.anchor_hold_pose and (self.action_anchor is None or self.anchor_x_absolute):
            raise ValueError("anchor_hold_pose needs an action anchor and incremental x "
                             "(a goal is not held)")
        if self.anchor_line is not None and (
                self.action_anchor is None or self.anchor_x_absolute or
                self.anchor_hold_pose or self.anchor_relative_pose):
            raise ValueError("anchor_line needs an action anchor, incremental x and "
                             "absolute lateral and heading targets that are not held")
        if self.anchor_stop_range is not None and not self.anchor_stop_line:
            raise ValueError("anchor_stop_range bounds the stop line: it needs "
                             "anchor_stop_line")
        if self.anchor_stop is not None and not self.anchor_stop_line:
            raise ValueError("anchor_stop replaces the stop line: it needs anchor_stop_line")
        if self.anchor_stop_line and self.action_anchor is None:
            raise ValueError("anchor_stop_line needs an action anchor")
        if self.action_names and len(self.action_names) != self.action_size:
            raise ValueError(f"{len(self.action_names)} action_names for action_size "
                             f"{self.action_size}")
        return self

    def for_phase(self, phase: int | None) -> ObservationLayout:
        """The layout as automaton phase ``phase`` acts: its :class:`PhaseAnchor` in the
        anchor and level fields (``self`` when phases share the layout's)."""
        if not self.phase_anchors or phase is None:
            return self
        if not 0 <= phase < len(self.phase_anchors):
            raise OracleError(f"operator {self.operator!r}: no phase {phase} among its "
                              f"{len(self.phase_anchors)} anchored phases")
        anchor = self.phase_anchors[phase]
        if anchor.is_plain and self.action_anchor is not None:  # an unanchored view
            plain = {**{k: v for k, v in OPTIONAL_FIELDS.items() if k != "reference_level"},
                     "action_anchor": None, "anchor_pose_dims": (), "anchor_height_dim": None,
                     "height_anchor": None, "held_entity": None, "phase_anchors": (),
                     "reference_level": anchor.reference_level}
            return ObservationLayout.model_validate({**self.model_dump(), **plain})
        return self.model_copy(update={**anchor.model_dump(), "phase_anchors": ()})

    # --- identity -----------------------------------------------------------------------
    @property
    def fingerprint(self) -> str:
        """SHA-256 (hex) of the canonical JSON of this layout (an unanchored layout hashes
        without the anchor fields, and :data:`OPTIONAL_FIELDS` at their default are left
        out, as layouts saved before they existed)."""
        data = canonical_layout_data(self.model_dump(mode="json"))
        canonical = json.dumps(data, sort_keys=True,
                               separators=(",", ":"), allow_nan=False)
        return hashlib.sha256(canonical.encode("utf-8")).hexdigest()

    @property
    def reduced_action_size(self) -> int:
        """Number of action dims the policy outputs (the active ones)."""
        return len(self.active_action_dims)

    def dimension_names(self) -> list[str]:
        """One name per observation dim, ``"<entity>.<component>.<axis>"``."""
        return [f"{f.entity}.{f.component}.{a}" for f in self.fields for a in f.axes]

    def require_fingerprint(self, expected: str, where: str = "policy") -> None:
        """Raise :class:`OracleError` unless this layout has fingerprint ``expected``."""
        if self.fingerprint != expected:
            raise OracleError(
                f"observation layout mismatch for operator {self.operator!r}: the {where} "
                f"expects layout {expected[:12]}, this one is {self.fingerprint[:12]}; rebuild "
                "the layout from the saved one (ObservationLayout.load) instead of anew")

    # --- files --------------------------------------------------------------------------
    def to_json(self) -> str:
        """This layout as JSON text, with its fingerprint for an integrity check on load."""
        data = self.model_dump(mode="json")
        data["fingerprint"] = self.fingerprint
        return json.dumps(data, indent=2, sort_keys=True) + "\n"

    @classmethod
    def from_json(cls, text: str, source: str | Path | None = None) -> ObservationLayout:
        """Parse :meth:`to_json` output; raises :class:`InputFormatError` naming ``source``
        when the text is not valid JSON, a field is wrong, or the stored fingerprint does
        not match the content (the file was edited)."""
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise InputFormatError(f"observation layout is not JSON: {exc.msg}", source,
                                   exc.lineno) from exc
        if not isinstance(data, dict):
            raise InputFormatError("observation layout must be a JSON object", source)
        stored = data.pop("fingerprint", None)
        if data.get("format_version", LAYOUT_FORMAT_VERSION) != LAYOUT_FORMAT_VERSION:
            raise InputFormatError(f"field 'format_version' is {data.get('format_version')!r}; "
                                   f"this version reads {LAYOUT_FORMAT_VERSION}", source)
        try:
            layout = cls.model_validate(data)
        except ValidationError as exc:
            first = exc.errors()[0]
            where = ".".join(str(p) for p in first["loc"]) or "layout"
            raise InputFormatError(f"field {where!r}: {first['msg']}", source) from exc
        if stored is not None and stored != layout.fingerprint:
            raise InputFormatError(
                "field 'fingerprint' does not match the layout (the file was edited or "
                "damaged); restore it from the policy's training run", source)
        return layout

    def save(self, path: str | Path) -> Path:
        """Write :meth:`to_json` to ``path`` through a temporary file and a rename."""
        target = Path(path)
        target.parent.mkdir(parents=True, exist_ok=True)
        handle, tmp = tempfile.mkstemp(prefix=f".{target.name}.", dir=target.parent)
        try:
            with os.fdopen(handle, "w", encoding="utf-8") as stream:
                stream.write(self.to_json())
            os.replace(tmp, target)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
        return target

    @classmethod
    def load(cls, path: str | Path) -> ObservationLayout:
        """Read a layout written by :meth:`save`."""
        source = Path(path)
        try:
            text = source.read_text(encoding="utf-8")
        except OSError as exc:
            raise InputFormatError(f"cannot read observation layout: {exc.strerror}",
                                   source) from exc
        return cls.from_json(text, source)


# --- eq. 21 -----------------------------------------------------------------------------
def operator_entities(action: Action) -> tuple[str, ...]:
    """The minimal entity set of an operator (eq. 21), in a fixed order.

    The parameters that appear in a precondition, add or delete effect, in the order of
    ``action.parameters``, followed by the constants (arguments without ``?``) that
    appear there, in order of first appearance. Parameters used only in inequalities are
    not included.
    """
    atoms = (*action.preconditions, *action.add_effects, *action.del_effects)
    used = {arg for atom in atoms for arg in atom.args}
    params = [p for p in action.parameters if p in used]
    constants: list[str] = []
    for atom in atoms:
        for arg in atom.args:
            if not arg.startswith("?") and arg not in constants:
                constants.append(arg)
    return (*params, *constants)


def active_action_dimensions(actions: Sequence[np.ndarray], tolerance: float = 1e-9
                             ) -> tuple[int, ...]:
    """Action dims that some demonstration uses: ``|a| > tolerance`` at some sample.

    ``actions`` are the operator's demonstrations, each ``(T, m)`` control references with
    the same ``m``. Raises :class:`OracleError` for an empty list, mismatched widths or
    non-finite values.
    """
    if not actions:
        raise OracleError("active_action_dimensions needs at least one demonstration")
    arrays = [np.asarray(a, dtype=float) for a in actions]
    width = arrays[0].shape[-1] if arrays[0].ndim == 2 else None
    for k, a in enumerate(arrays):
        if a.ndim != 2 or a.shape[1] != width:
            raise OracleError(f"demonstration {k}: actions must be (T, {width}), got {a.shape}")
        if not np.isfinite(a).all():
            raise OracleError(f"demonstration {k}: actions contain NaN/inf")
    used = np.zeros(width, dtype=bool)
    for a in arrays:
        used |= (np.abs(a) > tolerance).any(axis=0)
    return tuple(int(i) for i in np.flatnonzero(used))


AxesSpec = Sequence[str] | Mapping[str, Sequence[str]]


def _axes_for(spec: AxesSpec, entity: str) -> tuple[str, ...]:
    axes = spec.get(entity, POSITION_AXES) if isinstance(spec, Mapping) else spec
    axes = tuple(axes)
    if not axes or any(a not in POSITION_AXES for a in axes) or len(set(axes)) != len(axes):
        raise OracleError(f"position axes {axes} for {entity!r} must be distinct members of "
                          f"{POSITION_AXES}")
    return tuple(a for a in POSITION_AXES if a in axes)


def _assemble(operator: str, parameters: tuple[str, ...], entities: tuple[str, ...],
              blocks: list[tuple[str, Component, tuple[str, ...]]], **rest: Any
              ) -> ObservationLayout:
    fields = []
    position = 0
    for entity, component, axes in blocks:
        fields.append(ObservationField(name=f"{entity}.{component}", entity=entity,
                                       component=component, axes=axes, start=position,
                                       stop=position + len(axes)))
        position += len(axes)
    return ObservationLayout(operator=operator, parameters=parameters, entities=entities,
                             fields=tuple(fields), observation_size=position, **rest)


def _rotation_axes_for(axes: Sequence[str] | None, encoding: RotationEncoding
                       ) -> tuple[str, ...]:
    allowed = ROTATION_AXES[encoding]
    if axes is None:
        return allowed
    chosen = tuple(axes)
    if not chosen or any(a not in allowed for a in chosen) or len(set(chosen)) != len(chosen):
        raise OracleError(f"rotation axes {chosen} must be distinct members of {allowed} "
                          f"(rotation encoding {encoding!r})")
    return tuple(a for a in allowed if a in chosen)


def build_layout(action: Action, *, action_demonstrations: Sequence[np.ndarray] | None = None,
                 action_size: int | None = None, action_names: Sequence[str] = (),
                 rotation_encoding: RotationEncoding = "6d", offset_axes: AxesSpec = POSITION_AXES,
                 unused_tolerance: float = 1e-9,
                 relative_transform: Literal["unary", "all"] = "unary",
                 relative_axes: AxesSpec = POSITION_AXES,
                 rotation_axes: Sequence[str] | None = None) -> ObservationLayout:
    """The observation/action layout of one operator's policy.

    Observation: for each entity of :func:`operator_entities` (in that order) its
    ``offset`` on ``offset_axes`` (all three by default; a mapping entity -> axes restricts
    them per entity, e.g. a ground location seen only in ``("x", "y")``); for a unary
    operator also ``relative_translation`` and ``relative_rotation``. With
    ``relative_transform="all"`` every entity gets the relative transform (for platforms
    whose actions are expressed in the end-effector frame, e.g. a vehicle steering toward
    a pallet must see its heading error; eq. 22 alone gives world-axis offsets only).
    ``relative_axes`` restricts the relative translation's axes like ``offset_axes`` (a
    sequence, or a mapping entity -> axes) and ``rotation_axes`` the encoded relative
    rotation to a subset of :data:`ROTATION_AXES` ``[rotation_encoding]`` (``None``: all);
    e.g. a planar vehicle sees a pallet in ``("x", "y")`` with the yaw entries
    ``("r00", "r10")`` of the 6d encoding, leaving out heights and tilts that only carry
    perception noise.

    Actions: ``action_demonstrations`` (the operator's ``(T, m)`` control references) fix
    ``action_size`` and the active dims (:func:`active_action_dimensions`); without them
    all ``action_size`` dims are active. Raises :class:`OracleError` when neither is given,
    they disagree, or no dim is ever used.
    """
    entities = operator_entities(action)
    unary = len(entities) == 1
    blocks: list[tuple[str, Component, tuple[str, ...]]] = [
        (e, "offset", _axes_for(offset_axes, e)) for e in entities]
    if relative_transform not in ("unary", "all"):
        raise OracleError(f"relative_transform must be 'unary' or 'all', got "
                          f"{relative_transform!r}")
    rotation = _rotation_axes_for(rotation_axes, rotation_encoding)
    for entity in entities if (unary or relative_transform == "all") else ():
        blocks.append((entity, "relative_translation", _axes_for(relative_axes, entity)))
        blocks.append((entity, "relative_rotation", rotation))
    if action_demonstrations is not None:
        dims = active_action_dimensions(action_demonstrations, unused_tolerance)
        width = int(np.asarray(action_demonstrations[0]).shape[1])
        if action_size is not None and action_size != width:
            raise OracleError(f"operator {action.name!r}: action_size {action_size} but the "
                              f"demonstrations have {width} action dims")
        if not dims:
            raise OracleError(f"operator {action.name!r}: every action dim is zero in all "
                              "demonstrations; check the recordings or the action layout")
        action_size = width
    elif action_size is None:
        raise OracleError(f"operator {action.name!r}: give action_demonstrations or "
                          "action_size")
    else:
        dims = tuple(range(action_size))
    if action_names and len(action_names) != action_size:
        raise OracleError(f"operator {action.name!r}: {len(action_names)} action names for "
                          f"{action_size} action dims")
    return _assemble(action.name, tuple(action.parameters), entities, blocks, unary=unary,
                     rotation_encoding=rotation_encoding, action_size=action_size,
                     active_action_dims=dims, action_names=tuple(action_names))


def residual_layout(new_layout: ObservationLayout, base_layout: ObservationLayout,
                    parameter_map: Mapping[str, str] | None = None) -> ObservationLayout:
    """Only the observation dims a complementary skill adds to its base skill (paper 5.2.3).

    A dim ``(entity, component, axis)`` of ``new_layout`` is covered when ``base_layout``
    has the same component and axis for the corresponding base entity.
    ``parameter_map`` maps new entities to base entities; by default they correspond by
    position in ``entities``. The result keeps ``new_layout``'s action dims and records
    the base operator and its fingerprint. Raises :class:`OracleError` when nothing is
    left (the new skill is then not complementary: add its demonstrations to the base
    skill instead) or the map names unknown entities.
    """
    if parameter_map is None:
        parameter_map = dict(zip(new_layout.entities, base_layout.entities, strict=False))
    for new, base in parameter_map.items():
        if new not in new_layout.entities or base not in base_layout.entities:
            raise OracleError(f"parameter_map entry {new!r} -> {base!r}: {new!r} must be one of "
                              f"{new_layout.entities} and {base!r} one of "
                              f"{base_layout.entities}")
    covered = {(f.entity, f.component, a) for f in base_layout.fields for a in f.axes}
    if new_layout.rotation_encoding != base_layout.rotation_encoding:
        covered = {c for c in covered if c[1] != "relative_rotation"}
    blocks: list[tuple[str, Component, tuple[str, ...]]] = []
    for f in new_layout.fields:
        base_entity = parameter_map.get(f.entity)
        axes = tuple(a for a in f.axes if (base_entity, f.component, a) not in covered)
        if axes:
            blocks.append((f.entity, f.component, axes))
    if not blocks:
        raise OracleError(
            f"operator {new_layout.operator!r} adds no observation dims to "
            f"{base_layout.operator!r}; it is not complementary (train it as the same skill)")
    return _assemble(new_layout.operator, new_layout.parameters, new_layout.entities, blocks,
                     unary=new_layout.unary, rotation_encoding=new_layout.rotation_encoding,
                     action_size=new_layout.action_size,
                     active_action_dims=new_layout.active_action_dims,
                     action_names=new_layout.action_names,
                     complementary_to=base_layout.operator,
                     base_fingerprint=base_layout.fingerprint)


# --- eq. 22 -----------------------------------------------------------------------------
def _track_of(grounding: Any) -> dict[str, str] | None:
    """entity -> track id (rho^-1) from a Grounding or a track -> entity mapping."""
    if grounding is None:
        return None
    mapping = getattr(grounding, "mapping", grounding)
    inverse: dict[str, str] = {}
    for track, entity in dict(mapping).items():
        if entity in inverse:
            raise OracleError(f"grounding maps tracks {inverse[entity]!r} and {track!r} to the "
                              f"same entity {entity!r}; rho must be a bijection")
        inverse[entity] = track
    return inverse


def entity_keys(layout: ObservationLayout, binding: Mapping[str, str], grounding: Any = None
                ) -> dict[str, str]:
    """Layout entity -> the key of its pose (the bound entity name, or its track id when
    ``grounding`` is given), as :func:`build_observation` resolves them."""
    return _resolve(layout, binding, _track_of(grounding))


def _pose_stack(value: Any, name: str, needs_rotation: bool) -> np.ndarray:
    """``(N, 4, 4)`` (rotation identity when only positions were given) or an error."""
    array = None
    if not isinstance(value, Pose | PoseEstimate):
        try:
            array = np.asarray(value, dtype=float)
        except (TypeError, ValueError):  # poses, or a (position, quaternion) pair
            array = None
    if array is not None and array.ndim in (1, 2) and array.shape[-1] == 3:
        if needs_rotation:
            raise OracleError(f"{name} is a position only, but this layout needs its full pose "
                              "(relative rotation); pass a Pose or a (4, 4) matrix")
        if not np.isfinite(array).all():
            raise OracleError(f"{name} has NaN/inf coordinates")
        positions = array.reshape(-1, 3)
        stack = np.tile(np.eye(4), (len(positions), 1, 1))
        stack[:, :3, 3] = positions
        return stack
    try:
        if array is not None and array.ndim == 3:
            return np.stack([se3_matrix(m, f"{name}[{i}]") for i, m in enumerate(array)])
        if isinstance(value, list):
            return np.stack([se3_matrix(m, f"{name}[{i}]") for i, m in enumerate(value)])
        return se3_matrix(value, name)[None]
    except GeometryError as exc:
        raise OracleError(str(exc)) from exc


def _component_values(component: Component, encoding: RotationEncoding, entity: np.ndarray,
                      ee: np.ndarray) -> np.ndarray:
    """``(N, n_axes)`` values of a component for pose stacks ``(N, 4, 4)``."""
    offset = entity[:, :3, 3] - ee[:, :3, 3]
    if component == "offset":
        return offset
    ee_rot_t = np.transpose(ee[:, :3, :3], (0, 2, 1))
    if component == "relative_translation":
        return np.einsum("nij,nj->ni", ee_rot_t, offset)
    relative = ee_rot_t @ entity[:, :3, :3]
    if encoding == "6d":
        return np.concatenate([relative[:, :, 0], relative[:, :, 1]], axis=1)
    rotation = Rotation.from_matrix(relative)
    if encoding == "rotvec":
        return rotation.as_rotvec()
    quat = rotation.as_quat()
    return np.where(quat[:, 3:4] < 0, -quat, quat)


def _resolve(layout: ObservationLayout, binding: Mapping[str, str],
             inverse: dict[str, str] | None) -> dict[str, str]:
    """layout entity -> key of the pose dict, checking the binding against the layout."""
    unknown = sorted(set(binding) - set(layout.parameters))
    if unknown:
        raise OracleError(f"binding {dict(binding)} has {unknown}, which are not parameters of "
                          f"operator {layout.operator!r} {layout.parameters}; was it made for "
                          "another operator?")
    keys: dict[str, str] = {}
    for entity in layout.entities:
        if entity.startswith("?"):
            if entity not in binding:
                raise OracleError(f"binding for operator {layout.operator!r} lacks parameter "
                                  f"{entity!r}; it binds {sorted(binding)}")
            symbol = binding[entity]
        else:
            symbol = entity
        if inverse is not None:
            if symbol not in inverse:
                raise OracleError(f"entity {symbol!r} (for {entity!r} of {layout.operator!r}) has "
                                  f"no track in the grounding; grounded entities: "
                                  f"{sorted(inverse)}")
            symbol = inverse[symbol]
        keys[entity] = symbol
    return keys


def build_observation_sequence(layout: ObservationLayout, entity_poses: Mapping[str, Any],
                               ee_poses: Any, binding: Mapping[str, str], *,
                               grounding: Any = None) -> np.ndarray:
    """``(N, observation_size)`` observations for N time steps.

    ``entity_poses`` maps a pose key to a stack of N poses (``(N, 4, 4)``, a list of poses,
    or ``(N, 3)`` positions when the layout needs no rotation) and ``ee_poses`` is the
    end-effector's stack; a single pose broadcasts. Keys are symbolic entity names, or
    track ids when ``grounding`` (a :class:`~bop_core.grounding.Grounding` or a
    track -> entity mapping) is given. ``binding`` maps the operator's parameters to
    entity names. Raises :class:`OracleError` on a missing entity, a binding that does not
    fit the layout, mismatched lengths or a position where a pose is needed.
    """
    needs_rotation = any(f.component != "offset" for f in layout.fields)
    keys = _resolve(layout, binding, _track_of(grounding))
    ee = _pose_stack(ee_poses, "end-effector pose", needs_rotation)
    stacks: dict[str, np.ndarray] = {}
    for entity, key in keys.items():
        if key not in entity_poses:
            raise OracleError(f"no pose for {key!r} (entity {entity!r} of operator "
                              f"{layout.operator!r}); available: {sorted(entity_poses)}")
        stacks[entity] = _pose_stack(entity_poses[key], f"pose of {key!r}", needs_rotation)
    length = max([len(ee), *[len(s) for s in stacks.values()]])
    for name, stack in [("end-effector pose", ee), *stacks.items()]:
        if len(stack) not in (1, length):
            raise OracleError(f"{name} has {len(stack)} time steps, others have {length}")

    def full(stack: np.ndarray) -> np.ndarray:
        return np.broadcast_to(stack, (length, 4, 4))

    out = np.empty((length, layout.observation_size))
    for f in layout.fields:
        values = _component_values(f.component, layout.rotation_encoding,
                                   full(stacks[f.entity]), full(ee))
        canonical = component_axes(f.component, layout.rotation_encoding)
        out[:, f.slice] = values[:, [canonical.index(a) for a in f.axes]]
    return out


def build_observation(layout: ObservationLayout, entity_poses: Mapping[str, Any], ee_pose: Any,
                      binding: Mapping[str, str], *, grounding: Any = None,
                      expected_fingerprint: str | None = None) -> np.ndarray:
    """The ego-centric observation ``(observation_size,)`` of eq. 22 at one time step.

    ``entity_poses`` maps entity names (or track ids, with ``grounding``) to a pose or a
    position ``(3,)``; ``ee_pose`` is the end effector's pose (or position when the layout
    needs no rotation). With ``expected_fingerprint`` (the one stored with the policy) a
    different layout raises :class:`OracleError` before anything is computed.
    """
    if expected_fingerprint is not None:
        layout.require_fingerprint(expected_fingerprint)
    return build_observation_sequence(layout, entity_poses, ee_pose, binding,
                                      grounding=grounding)[0]


# --- action pruning ---------------------------------------------------------------------
def expand_action(layout: ObservationLayout, reduced: np.ndarray) -> np.ndarray:
    """The full control reference ``(..., action_size)`` from the policy's active dims
    ``(..., reduced_action_size)``; the dropped dims are held at zero."""
    reduced = np.asarray(reduced, dtype=float)
    if reduced.shape[-1:] != (layout.reduced_action_size,):
        raise OracleError(f"operator {layout.operator!r}: reduced action has shape "
                          f"{reduced.shape}, expected (..., {layout.reduced_action_size}) for "
                          f"active dims {layout.active_action_dims}")
    full = np.zeros((*reduced.shape[:-1], layout.action_size))
    full[..., list(layout.active_action_dims)] = reduced
    return full


def reduce_action(layout: ObservationLayout, full: np.ndarray) -> np.ndarray:
    """The active dims ``(..., reduced_action_size)`` of control references
    ``(..., action_size)`` (training targets for the policy)."""
    full = np.asarray(full, dtype=float)
    if full.shape[-1:] != (layout.action_size,):
        raise OracleError(f"operator {layout.operator!r}: action has shape {full.shape}, "
                          f"expected (..., {layout.action_size})")
    return full[..., list(layout.active_action_dims)]
