"""Native copies of the params records that the laws read at every evaluation.

Compiled by mypyc, a field of a class defined here is read as a C struct member; a field of a params
record (a Python dataclass of modelmath.params) by a generic attribute lookup, which was about 30 % of a
plant step's instructions (callgrind, paper-tracking-2's plant). The laws' public functions take either
the params record or its native copy (`Plant`, `Kinematic`, `Dynamic`) and read the copy, built once per
record (`plant_constants`, `kinematic_constants`, `dynamic_constants`). Values are the record's own, and
the derived ones (alpha0, theta0) the same expressions as the records' properties: the same numbers.

A class mypyc compiles declares its attributes in its body, so each copy lists its record's fields again;
tests/test_declared_once.py fails, naming the line to add, when a record and its copy differ
(docs/adding-a-parameter.md).
"""
from __future__ import annotations

from typing import Any, Callable, cast

from .params import DynamicGains, KinematicGains, PlantParams

__all__ = ["PlantConstants", "KinematicConstants", "DynamicConstants", "Plant", "Kinematic", "Dynamic",
           "plant_constants", "kinematic_constants", "dynamic_constants", "KEPT"]

KEPT = 256
"""Native copies kept (of the records last met); each entry holds its record, so an id is never reused."""
_COPIES: dict[int, tuple[object, object]] = {}


def _copy(p: object, make: Callable[[Any], object]) -> object:
    """The native copy `make(p)` of record `p`, built at the first call for `p`."""
    hit = _COPIES.get(id(p))
    if hit is not None and hit[0] is p:
        return hit[1]
    if len(_COPIES) >= KEPT:
        _COPIES.clear()
    copy = make(p)
    _COPIES[id(p)] = (p, copy)
    return copy


class PlantConstants:
    """`PlantParams`' fields."""

    model: str
    a: float
    b: float
    c: float
    r: float
    m: float
    I: float
    k_s: float
    x_icr0: float
    friction_map: int
    mu_l: float
    mu_s: float
    friction_wavelength: float

    def __init__(self, p: PlantParams) -> None:
        self.model, self.a, self.b, self.c, self.r, self.m, self.I = p.model, p.a, p.b, p.c, p.r, p.m, p.I
        self.k_s, self.x_icr0, self.friction_map = p.k_s, p.x_icr0, p.friction_map
        self.mu_l, self.mu_s, self.friction_wavelength = p.mu_l, p.mu_s, p.friction_wavelength


class KinematicConstants:
    """`KinematicGains`' fields and alpha0."""

    k1: float
    k2: float
    alpha1: float
    eps1: float
    delta_d0: float
    phi: float
    x0: float
    a: float
    b: float
    alpha0: float

    def __init__(self, k: KinematicGains) -> None:
        self.k1, self.k2, self.alpha1, self.eps1, self.delta_d0 = k.k1, k.k2, k.alpha1, k.eps1, k.delta_d0
        self.phi, self.x0, self.a, self.b = k.phi, k.x0, k.a, k.b
        self.alpha0 = k.alpha0


class DynamicConstants:
    """`DynamicGains`' fields and theta0."""

    k3: float
    eps2: float
    rho: float
    m0: float
    I0: float
    mu_l0: float
    mu_s0: float
    tau_max: float
    k_s: float
    x0: float
    a: float
    b: float
    c: float
    r: float
    theta0: tuple[float, float, float, float]

    def __init__(self, g: DynamicGains) -> None:
        self.k3, self.eps2, self.rho, self.m0, self.I0 = g.k3, g.eps2, g.rho, g.m0, g.I0
        self.mu_l0, self.mu_s0, self.tau_max, self.k_s = g.mu_l0, g.mu_s0, g.tau_max, g.k_s
        self.x0, self.a, self.b, self.c, self.r = g.x0, g.a, g.b, g.c, g.r
        self.theta0 = g.theta0


Plant = PlantParams | PlantConstants
Kinematic = KinematicGains | KinematicConstants
Dynamic = DynamicGains | DynamicConstants


def plant_constants(p: Plant) -> PlantConstants:
    """The native copy of `p` (`p` itself if it is one)."""
    return p if isinstance(p, PlantConstants) else cast(PlantConstants, _copy(p, PlantConstants))


def kinematic_constants(k: Kinematic) -> KinematicConstants:
    """The native copy of `k` (`k` itself if it is one)."""
    return k if isinstance(k, KinematicConstants) else cast(KinematicConstants, _copy(k, KinematicConstants))


def dynamic_constants(g: Dynamic) -> DynamicConstants:
    """The native copy of `g` (`g` itself if it is one)."""
    return g if isinstance(g, DynamicConstants) else cast(DynamicConstants, _copy(g, DynamicConstants))
