"""Named scenarios of ``benchmark.md`` and ``--set`` overrides.

A :class:`Scenario` is a plant parameter set, a controller parameter set and
the experiment (stop time, communication step). ``--set`` names are
``plant.NAME`` and ``ctrl.NAME`` exactly as in the FMUs.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from fmu_controller.law import ControllerParameters
from plant_models.parameters import ParameterError, parse_settings  # noqa: F401 (parse_settings: here too)
from plant_models.plant import PlantParameters

__all__ = ["Scenario", "SCENARIOS", "make_scenario", "parse_settings"]


@dataclass
class Scenario:
    """One experiment: plant, controller and time settings."""

    name: str
    plant: PlantParameters
    ctrl: ControllerParameters
    stop_time: float = 20.0
    step: float = 1e-3
    notes: str = field(default="")

    @property
    def n(self) -> int:
        return self.plant.sizes["n"]

    def set(self, name: str, value) -> None:
        """Set ``plant.NAME`` or ``ctrl.NAME`` (value as text or number)."""
        comp, _, var = name.partition(".")
        params = {"plant": self.plant, "ctrl": self.ctrl}.get(comp)
        if params is None or not var:
            raise ParameterError(f"--set {name}: names are plant.NAME or ctrl.NAME")
        known = list(params.as_dict())
        if var not in known and not any(k.startswith(var + "[") for k in known):
            from cosim.master import no_variable
            raise ParameterError(no_variable(comp, var, known))    # worded as nnhfc run's
        params.set(var, value)

    def apply(self, settings: dict) -> Scenario:
        for k, v in settings.items():
            self.set(k, v)
        return self

    def validate(self) -> None:
        self.plant.validate()
        self.ctrl.validate()
        if not self.stop_time > 0:
            raise ParameterError(f"stop time = {self.stop_time!r}: must be > 0")
        if not self.step > 0:
            raise ParameterError(f"step = {self.step!r}: must be > 0")


def _default(n=2):
    return Scenario("default", PlantParameters(n), ControllerParameters(n),
                    notes="two-link arm on the wall x = 1.2 m (benchmark.md)")


def _three_link_wall():
    geometry = dict(a=0.8, wall_x=1.6)
    plant = PlantParameters(3, **geometry, q1_start=[0.9, -0.9])
    ctrl = ControllerParameters(3, **geometry, q1_offset=[0.7, -0.9], q1_amplitude=[0.3, 0.2],
                                q1_omega=[1.0, 0.7])
    return Scenario("three_link_wall", plant, ctrl, notes="three-link arm on the wall x = 1.6 m")


def _two_link_circle():
    geometry = dict(surface="circle", circle_x=1.0, circle_y=0.2, circle_R=0.4)
    plant = PlantParameters(2, **geometry, q1_start=1.45)
    ctrl = ControllerParameters(2, **geometry, q1_offset=1.25, q1_amplitude=0.2)
    return Scenario("two_link_circle", plant, ctrl,
                    notes="two-link arm on the circle R = 0.4 m about (1.0, 0.2)")


SCENARIOS = {
    "default": _default,
    "three_link_wall": _three_link_wall,
    "two_link_circle": _two_link_circle,
}


def make_scenario(name: str = "default", settings: dict | None = None) -> Scenario:
    """A fresh copy of scenario ``name`` with ``settings`` applied and validated."""
    try:
        factory = SCENARIOS[name]
    except KeyError:
        raise ParameterError(
            f"scenario {name!r} is unknown; choose one of {', '.join(SCENARIOS)}") from None
    sc = factory()
    sc.apply(settings or {})
    sc.validate()
    return sc
