"""Virtual environments: what the operator should feel, as τ_ref(θ, θ̇, θ̈).

* **disk** (thesis eq. 6.11): a disk of inertia I tied to ground by a spring k
  and a damper b, τ_ref = I·θ̈ + b·θ̇ + k·(θ − θ₀).
* **rack** (thesis case study, fig. 6.15): the knob drives a rack through a
  pinion of radius r; the rack carries a mass m held to a wall by a spring K
  and a damper c. With x = r·θ the knob feels I = m·r², b = c·r², k = K·r².
* **wall**: a one-sided virtual wall at θ_w; inside it (θ > θ_w for
  ``above``, θ < θ_w for ``below``), τ_ref = s·k·p + b·θ̇ with p ≥ 0 the
  penetration and s = +1 (above) or −1 (below); outside, nothing. A wall only
  pushes out: where the damper would make it pull the knob in (leaving fast),
  τ_ref is 0 (``s·τ_ref ≥ 0``).

Units: θ rad, θ̇ rad/s, θ̈ rad/s², τ N·m, I N·m·s²/rad, b N·m·s/rad, k N·m/rad.

The kinds are one name-keyed table, :data:`KINDS` (name, one line, how a set's
``[environment]`` builds it); ``environment.kind`` is validated against its names
(:data:`hapticbox.common.params.ENVIRONMENTS` is a view of them, read lazily:
``common`` does not import ``hapticbox.target`` at import).

A third-party package adds a kind without touching hapticbox, through the
entry-point group ``hapticbox.environments``: the entry point's name is the
kind's name and its object a :class:`Kind` whose ``build`` maps the set's
``[environment]`` fields onto an :class:`Environment` (I, b, k about a rest
angle; every kind but ``wall`` renders the linear law, eq. 6.11, in the
sequential and the batch loop alike)::

    [project.entry-points."hapticbox.environments"]
    spring = "mypackage.environments:SPRING"

An entry point that cannot be imported, is no Kind, or whose name is taken is
listed by :func:`broken` with why and never used (the loading is
:class:`hapticbox.common.plugins.Plugins`, shared by every extensible table).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Final

from hapticbox.common.errors import ParameterError
from hapticbox.common.params import EnvironmentParams
from hapticbox.common.plugins import Broken, Plugins, instances
from hapticbox.common.settings import Rule
from hapticbox.target.control.laws import disk_reference


@dataclass(frozen=True, slots=True)
class Environment:
    """A virtual environment, linear (disk, rack) or one-sided (wall)."""

    kind: str
    I: float  # N·m·s²/rad
    b: float  # N·m·s/rad
    k: float  # N·m/rad
    rest: float  # θ₀ or θ_w, rad
    sign: float = 1.0  # wall: +1 forbids θ > θ_w, −1 forbids θ < θ_w

    @property
    def linear(self) -> bool:
        return self.kind != "wall"

    def reference(self, theta: float, omega: float, alpha: float) -> float:
        """τ_ref, N·m: the torque the operator should apply (eq. 6.11)."""
        if self.kind == "wall":
            p = self.sign * (theta - self.rest)  # penetration, rad
            if p <= 0.0:
                return 0.0
            tau = self.sign * (self.k * p) + self.b * omega
            return tau if self.sign * tau > 0.0 else 0.0  # never sticky: no pull into the wall
        return disk_reference(self.I, self.b, self.k, self.rest, theta, omega, alpha)  # NaN α: fine if I = 0


@dataclass(frozen=True)
class Kind:
    """One kind of virtual environment, as :data:`KINDS` lists it."""

    name: str
    description: str
    build: Callable[[EnvironmentParams], Environment]


def _disk(p: EnvironmentParams) -> Environment:
    return Environment("disk", p.inertia, p.damping, p.stiffness, p.rest_angle)


def _rack(p: EnvironmentParams) -> Environment:
    r2 = p.pinion_radius**2  # x = r·θ: I = m·r², b = c·r², k = K·r²
    return Environment("rack", p.mass * r2, p.linear_damping * r2, p.linear_stiffness * r2, 0.0)


def _wall(p: EnvironmentParams) -> Environment:
    return Environment(
        "wall", 0.0, p.damping, p.stiffness, p.wall_angle, 1.0 if p.wall_side == "above" else -1.0
    )


#: the entry-point group third-party kinds register under
ENTRY_POINT_GROUP: Final = "hapticbox.environments"


#: every kind by name: the one table (the built-ins, then the entry points of
#: :data:`ENTRY_POINT_GROUP`)
KINDS: Final = Plugins[Kind](ENTRY_POINT_GROUP, instances(Kind, "environment Kind"))
for _k in (
    Kind("disk", "a disk of inertia I on a spring k and a damper b to ground (eq. 6.11)", _disk),
    Kind("rack", "a mass on a rack driven by a pinion of radius r, sprung to a wall (fig. 6.15)", _rack),
    Kind("wall", "a one-sided wall at wall_angle: stiffness k and damping b inside it", _wall),
):
    KINDS.add(_k.name, _k)


def kind_names() -> tuple[str, ...]:
    """The kinds' names, in table order (the built-ins, then the plug-ins)."""
    return KINDS.names()


def broken() -> list[Broken]:
    """Entry points of :data:`ENTRY_POINT_GROUP` that are not used, with why."""
    return KINDS.broken()


def from_params(p: EnvironmentParams) -> Environment:
    """The environment a parameter set describes."""
    kind = KINDS.find(p.kind)
    if kind is None:
        rule = Rule("str", choices=kind_names())
        why = rule.message(p.kind, "is not allowed") + KINDS.unknown_suffix(p.kind)
        raise ParameterError([("environment.kind", why)])
    env = kind.build(p)
    if not isinstance(env, Environment):
        raise ParameterError(
            [
                (
                    "environment.kind",
                    f"{p.kind!r} built {type(env).__name__}, not an Environment (a broken plug-in)",
                )
            ]
        )
    return env
