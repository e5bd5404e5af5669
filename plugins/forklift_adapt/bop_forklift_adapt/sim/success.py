"""The paper's two success criteria for pallet handling (section 5.2.1).

- **strong success**: the task is done, no contact force proxy exceeded
  ``strong_force_n`` (a strong collision) and the pallet displacement is below
  ``max_displacement_m`` (10 cm);
- **soft success**: the task is done with at most minor contacts, i.e. no contact above
  ``damage_force_n``, and the displacement is below ``max_displacement_m``.

So every strong success is a soft success. With the default contact model
(:mod:`bop_forklift_adapt.sim.handling`) a loaded pallet (325 kg) slides at about
1.3 kN: pushing a pallet or hitting a block head on is a strong collision, scraping a
block with a tine (a few millimetres of penetration) is a minor contact, and only
unyielding contacts (truck, ground, pressing on a pallet) reach the damage level.

Displacement: for loading, how far contacts pushed the pallet before it was lifted; for
unloading, the horizontal distance between the pallet frame where it was set down (and
left after the forks withdrew) and the target's pallet frame.
"""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field


class SuccessCriteria(BaseModel):
    """Thresholds of the strong and soft criteria (N, m)."""

    model_config = ConfigDict(frozen=True)
    strong_force_n: float = Field(default=1000.0, gt=0)
    damage_force_n: float = Field(default=4000.0, gt=0)
    max_displacement_m: float = Field(default=0.10, gt=0)


class TaskOutcome(BaseModel):
    """The verdict on one load or unload: ``done`` (the pallet is where the task wanted it:
    on the forks, or resting at its target), the peak contact force (N), the displacement
    (m), both criteria and the reasons for a failure in plain words."""

    model_config = ConfigDict(frozen=True)
    done: bool
    max_force_n: float
    displacement_m: float
    strong: bool
    soft: bool
    reasons: tuple[str, ...] = ()


def judge(done: bool, max_force_n: float, displacement_m: float,
          criteria: SuccessCriteria | None = None, extra_reasons: tuple[str, ...] = ()
          ) -> TaskOutcome:
    """Apply the strong and soft criteria (module docstring) to one task's measurements."""
    c = criteria or SuccessCriteria()
    reasons = list(extra_reasons)
    if not done:
        reasons.append("task not completed")
    if displacement_m >= c.max_displacement_m:
        reasons.append(f"pallet displaced {displacement_m:.3f} m (limit "
                       f"{c.max_displacement_m:.2f} m)")
    base_ok = done and displacement_m < c.max_displacement_m and not extra_reasons
    strong = base_ok and max_force_n <= c.strong_force_n
    soft = base_ok and max_force_n <= c.damage_force_n
    if max_force_n > c.damage_force_n:
        reasons.append(f"contact force {max_force_n:.0f} N above the damage level "
                       f"{c.damage_force_n:.0f} N")
    elif max_force_n > c.strong_force_n:
        reasons.append(f"strong collision: contact force {max_force_n:.0f} N above "
                       f"{c.strong_force_n:.0f} N")
    return TaskOutcome(done=done, max_force_n=max_force_n, displacement_m=displacement_m,
                       strong=strong, soft=soft, reasons=tuple(reasons))
