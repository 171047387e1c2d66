"""The parameters of one wet impact, and what follows from them (Fingerle & Herminghaus,
arXiv:0708.2597, give the model)."""

from __future__ import annotations

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .._core.ranges import FIELD_RANGES, describe_range, in_range
from . import forces
from .restitution import alpha_from_eps

GEOMETRIES = ("sphere-plate", "sphere-sphere")
DRAG_LAWS = ("stokes", "schiller-naumann", "morrison")
BRIDGE_MODELS = ("static", "dynamic")
# Willett et al. (2000): the closed form (their eq. 12) or the full numerical fit (appendix)
CAPILLARY_LAWS = ("willett", "willett-full")
# Willett et al. (2000) eq. 15, or Lian, Thornton & Adams (1993)
RUPTURE_LAWS = ("willett", "lian")
# Willett's radius at a wall: 2R by the Derjaguin approximation (ours, MercuryDPM's), or R
# (YADE's); sphere-sphere always uses R (two equal spheres)
WALL_RADII = ("2R", "R")
# Every static option of `Params`, in one tuple: a compiled program depends on each, and the
# command line, the fit files and the fits read them from here
STATIC_OPTIONS = (
    "geometry", "clamp", "drag", "bridge", "capillary", "rupture", "wall_radius", "buoyancy",
)  # fmt: skip


def _as_float(x, name: str = "field") -> Float[Array, "*shape"]:
    try:
        return jnp.asarray(x, dtype=jnp.float64)
    except (TypeError, ValueError):
        raise ValueError(
            f"Params.{name} must be a number or an array of numbers, got {x!r}"
        ) from None


def _field(default: float, name: str):
    return eqx.field(default=default, converter=lambda x: _as_float(x, name))


def _is_concrete(x) -> bool:
    return not isinstance(x, jax.core.Tracer)


class Params(eqx.Module):
    """Parameters of a sphere hitting a wetted plate (or a second sphere), in SI units.

    Defaults are the paper's experiment: a 1 mm glass bead on wet glass, in air.
    Every float field is stored as a float64 array, so changing a value never recompiles;
    fields may also be arrays of one shape (a batch) to be `vmap`-ed over.

    **Arguments:**

    - `R`: sphere radius [m].
    - `rho`: sphere density [kg/m^3].
    - `g`: gravity [m/s^2] (dropped in the sphere-sphere centre-of-mass frame).
    - `E_star`: effective contact modulus [Pa], 1/E* = sum of (1 - nu^2)/E.
    - `eps`: dry restitution coefficient, in [1e-4, 1].
    - `gamma`: liquid surface tension [N/m].
    - `theta`: contact angle [rad], in [0, pi/2).
    - `Vt`: bridge volume V / R^3 (0: a dry contact, no bridge).
    - `eta`: liquid viscosity [Pa s].
    - `delta`: roughness cutoff of the lubrication force [m].
    - `h_film`: film thickness felt on approach [m] (0: none, as in the paper).
    - `eta_air`, `rho_air`: air viscosity [Pa s] and density [kg/m^3].
    - `geometry`: `"sphere-plate"` (the experiment) or `"sphere-sphere"` (two equal grains).
    - `clamp`: clamp the contact force at >= 0 (a contact can push, never pull).
    - `drag`: air drag, `"stokes"` (Re << 1), `"schiller-naumann"` (Re < 800) or
      `"morrison"` (the standard drag curve to Re = 10^6: real balls).
    - `tau_b`: the bridge's formation time [s] (`bridge="dynamic"`); 0: the capillary-wave
      time sqrt(rho_liq h_b^3 / gamma) (`Params.bridge_time`).
    - `rho_liq`: liquid density [kg/m^3] (the capillary-wave time).
    - `bridge`: `"static"` (quasi-static Willett bridge: full volume Vt from first touch) or
      `"dynamic"` (the volume gathers towards Vt with time constant `bridge_time` while the
      surfaces are within the bridge's reach `h_b`; docs/model.md, section 4).
    - `capillary`: the bridge force, `"willett"` (Willett et al. 2000, eq. 12, the closed
      form the paper uses) or `"willett-full"` (their numerical fit, appendix eq. A1: a
      weaker pull at contact for larger bridges, its angle dependence fitted).
    - `rupture`: the rupture distance, `"willett"` (Willett et al. 2000, eq. 15) or
      `"lian"` (Lian, Thornton & Adams 1993: (1 + theta/2) V^(1/3)).
    - `wall_radius`: Willett's sphere radius Rb at a wall (sphere-plate): `"2R"` (the
      Derjaguin approximation; MercuryDPM's convention) or `"R"` (YADE's: half the force at
      contact). Two spheres use Rb = R either way. `impactsim.dem_preset` names the
      combinations the common DEM codes use.
    - `buoyancy`: the surrounding fluid's buoyancy and added mass (Maxey & Riley 1983), for
      a sphere in a liquid: the fluid's density is `rho_air` (and its viscosity `eta_air`);
      the weight becomes (m - m_f) g and the inertia m + m_f / 2, m_f = 4/3 pi R^3 rho_air.
      Impacts only (a drop's flights do not take it yet). Off by default: in air both are
      ~5e-4 of the weight and the mass.
    """

    R: Float[Array, "*batch"] = _field(1e-3, "R")
    rho: Float[Array, "*batch"] = _field(2500.0, "rho")
    g: Float[Array, "*batch"] = _field(9.81, "g")
    E_star: Float[Array, "*batch"] = _field(36.8e9, "E_star")
    eps: Float[Array, "*batch"] = _field(0.82, "eps")
    gamma: Float[Array, "*batch"] = _field(0.072, "gamma")
    theta: Float[Array, "*batch"] = _field(0.0, "theta")
    Vt: Float[Array, "*batch"] = _field(0.25, "Vt")
    eta: Float[Array, "*batch"] = _field(1.0e-3, "eta")
    delta: Float[Array, "*batch"] = _field(1e-6, "delta")
    h_film: Float[Array, "*batch"] = _field(0.0, "h_film")
    eta_air: Float[Array, "*batch"] = _field(1.8e-5, "eta_air")
    rho_air: Float[Array, "*batch"] = _field(1.2, "rho_air")
    tau_b: Float[Array, "*batch"] = _field(0.0, "tau_b")
    rho_liq: Float[Array, "*batch"] = _field(1000.0, "rho_liq")
    # the options as str, checked against GEOMETRIES, DRAG_LAWS and BRIDGE_MODELS below: a
    # Literal would let a runtime type checker raise a bare type error before the ValueError
    # that names the choices
    geometry: str = eqx.field(default="sphere-plate", static=True)
    clamp: bool = eqx.field(default=True, static=True)
    drag: str = eqx.field(default="stokes", static=True)
    bridge: str = eqx.field(default="static", static=True)
    capillary: str = eqx.field(default="willett", static=True)
    rupture: str = eqx.field(default="willett", static=True)
    wall_radius: str = eqx.field(default="2R", static=True)
    buoyancy: bool = eqx.field(default=False, static=True)

    def __check_init__(self):
        if not jax.config.jax_enable_x64:
            # contact lasts ~8 us inside ~0.1 s flights, overlaps are ~1 um in mm gaps: float32
            # loses the contact's energies and the ledger (`import impactsim` turns it on)
            raise RuntimeError(
                "impactsim needs float64, and jax_enable_x64 was switched off after importing "
                "impactsim; leave it on (jax.config.update('jax_enable_x64', True))"
            )
        for name, allowed in (
            ("geometry", GEOMETRIES),
            ("drag", DRAG_LAWS),
            ("bridge", BRIDGE_MODELS),
            ("capillary", CAPILLARY_LAWS),
            ("rupture", RUPTURE_LAWS),
            ("wall_radius", WALL_RADII),
        ):
            value = getattr(self, name)
            if value not in allowed:
                raise ValueError(f"Params.{name} must be one of {allowed}, got {value!r}")
        for name in ("clamp", "buoyancy"):
            value = getattr(self, name)
            if not isinstance(value, bool):
                raise ValueError(f"Params.{name} must be True or False, got {value!r}")
        if self.two_spheres and self.wall_radius != "2R":
            raise ValueError(
                "Params.wall_radius is the convention at a wall; two equal spheres have "
                f"Willett's radius R by definition (got wall_radius={self.wall_radius!r} with "
                "geometry='sphere-sphere')"
            )
        for name in FIELD_RANGES:
            value = getattr(self, name)
            if not _is_concrete(value):
                continue  # traced: checked inside the program (`results.range_result`)
            arr = np.asarray(value)
            ok = in_range(name, arr)
            if not np.all(ok):
                bad = arr[~ok] if arr.ndim else arr
                unit = FIELD_RANGES[name][4]
                shown = f"{float(np.ravel(bad)[0])!r}" + (f" {unit}" if unit else "")
                raise ValueError(
                    f"Params.{name} = {shown} is outside its allowed range {describe_range(name)}"
                )

        if self.capillary == "willett-full":
            self._check_willett_fit()
        if self.bridge == "dynamic" and _is_concrete(self.gamma) and _is_concrete(self.tau_b):
            no_wave = (np.asarray(self.gamma) <= 0) & (np.asarray(self.tau_b) <= 0)
            if np.any(no_wave):
                raise ValueError(
                    "bridge='dynamic' with gamma = 0 has no capillary-wave time to gather "
                    "its bridge: give tau_b > 0"
                )
        if self.bridge == "dynamic" and self.capillary != "willett":
            raise ValueError(
                "bridge='dynamic' takes Willett's closed-form force (capillary='willett'), "
                f"whose pull in contact does not depend on the volume; got {self.capillary!r}"
            )

    def _check_willett_fit(self):
        # the fit approaches a finite pull at contact only where f4 < 0 (ln^2 S+ wins as
        # S+ -> 0); elsewhere it is used outside the volumes and angles it was fitted to
        if not (_is_concrete(self.Vt) and _is_concrete(self.theta) and _is_concrete(self.R)):
            return
        Vw = np.asarray(self.Vw, dtype=float)
        theta = np.broadcast_to(np.asarray(self.theta, dtype=float), Vw.shape)
        f4 = forces.willett_fit_coefficients(Vw, theta, xp=np)[3]
        bad = (Vw > 0) & ~(f4 < 0)
        if np.any(bad):
            at = np.argwhere(bad)[0] if Vw.ndim else ()
            raise ValueError(
                f"capillary='willett-full' is outside Willett's fit at Vw = V / Rb^3 = "
                f"{float(Vw[tuple(at)]):.3g}, theta = {float(theta[tuple(at)]):.3g} rad (its "
                "f4 >= 0: no finite pull at contact); use capillary='willett'"
            )

    def replace(self, **changes) -> Params:
        """A copy with some fields changed (validated like a new `Params`)."""
        unknown = set(changes) - {f.name for f in dataclasses.fields(self)}
        if unknown:
            raise ValueError(f"Params has no field(s) {sorted(unknown)}")
        return dataclasses.replace(self, **changes)

    def vmap_axes(self):
        """`in_axes` for `jax.vmap`: 0 for batched (array-valued) fields, None for scalars.

        Example: `jax.vmap(impact, in_axes=(params.vmap_axes(), 0))(params, v_in)`.
        """
        return jax.tree.map(lambda x: 0 if jnp.ndim(x) else None, self)

    def float_fields(self) -> dict[str, Float[Array, "*batch"]]:
        """The float fields by name, in declaration order."""
        return {name: getattr(self, name) for name in FIELD_RANGES}

    # --- derived quantities ---------------------------------------------------------------

    @property
    def two_spheres(self) -> bool:
        return self.geometry == "sphere-sphere"

    @property
    def m(self) -> Float[Array, "*batch"]:
        """Sphere mass 4/3 pi R^3 rho [kg]."""
        return 4.0 / 3.0 * jnp.pi * self.R**3 * self.rho

    @property
    def Rs(self) -> Float[Array, "*batch"]:
        """Reduced radius: R on a plate, R/2 for two equal spheres [m]."""
        return self.R / 2 if self.two_spheres else self.R

    @property
    def m_fluid(self) -> Float[Array, "*batch"]:
        """Mass of the fluid the sphere displaces, 4/3 pi R^3 rho_air [kg]."""
        return 4.0 / 3.0 * jnp.pi * self.R**3 * self.rho_air

    @property
    def inertia(self) -> Float[Array, "*batch"]:
        """One sphere's inertia [kg]: m, or with `buoyancy` m + m_fluid / 2 (the added
        mass of the fluid it carries along)."""
        return self.m + 0.5 * self.m_fluid if self.buoyancy else self.m

    @property
    def ms(self) -> Float[Array, "*batch"]:
        """Reduced inertia: `inertia` on a plate, half of it for two equal spheres [kg]."""
        return self.inertia / 2 if self.two_spheres else self.inertia

    @property
    def g_apparent(self) -> Float[Array, "*batch"]:
        """The acceleration gravity gives a free sphere [m/s^2]: g, or with `buoyancy`
        g (m - m_fluid) / (m + m_fluid / 2) (weight over inertia)."""
        if self.buoyancy:
            return self.g * (self.m - self.m_fluid) / self.inertia
        return self.g

    @property
    def weight(self) -> Float[Array, "*batch"]:
        """The force of gravity on the gap [N]: m g on a plate, (m - m_fluid) g with
        `buoyancy`, 0 for two spheres."""
        mass = self.m - self.m_fluid if self.buoyancy else self.m
        return mass * self.g_eff

    @property
    def Rb(self) -> Float[Array, "*batch"]:
        """Willett's sphere radius: 2 Rs by the Derjaguin approximation (R for two spheres,
        2R at a wall), or R at a wall with `wall_radius="R"` [m]."""
        if self.wall_radius == "R":
            return self.R
        return 2.0 * self.Rs

    @property
    def Vw(self) -> Float[Array, "*batch"]:
        """Willett's dimensionless bridge volume V / Rb^3."""
        return self.Vt * self.R**3 / self.Rb**3

    @property
    def F0(self) -> Float[Array, "*batch"]:
        """Capillary force at contact [N]: 2 pi Rb gamma cos(theta) (Willett's closed form),
        or 2 pi Rb gamma exp(f1) (his full fit's limit at contact, `capillary_fit`)."""
        scale = 2.0 * jnp.pi * self.Rb * self.gamma
        if self.capillary == "willett-full":
            return scale * jnp.exp(self.capillary_fit[0])
        return scale * jnp.cos(self.theta)

    @property
    def capillary_fit(self) -> tuple[Float[Array, "*batch"], ...]:
        """Willett's full-fit coefficients (f1, f2, f3, f4) at this volume and angle."""
        return forces.willett_fit_coefficients(self.Vw, self.theta)

    @property
    def s_c(self) -> Float[Array, "*batch"]:
        """Rupture distance [m] of the full bridge (volume Vt); 0 when dry. Willett's
        Rb (1 + theta/2) (Vw^(1/3) + 0.1 Vw^(2/3)), or Lian's (1 + theta/2) V^(1/3)."""
        return forces.rupture_distance(self.Rb, self.Vw, self.theta, self.rupture)

    @property
    def h_b(self) -> Float[Array, "*batch"]:
        """The bridge's reach [m]: the rim gap of a bridge of volume Vt, R sqrt(Vt / pi) on
        a plate, R sqrt(2 Vt / pi) between two spheres (twice the paper's half-gap
        R sqrt(Vt / 2 pi)). Within it the dynamic bridge gathers liquid."""
        factor = 2.0 if self.two_spheres else 1.0
        return self.R * jnp.sqrt(factor * self.Vt / jnp.pi)

    @property
    def bridge_time(self) -> Float[Array, "*batch"]:
        """The dynamic bridge's time constant [s]: `tau_b`, or where it is 0 the
        capillary-wave time sqrt(rho_liq h_b^3 / gamma) (5.6e-4 s for the defaults)."""
        gamma = jnp.where(self.gamma > 0, self.gamma, 1.0)
        wave = jnp.where(self.gamma > 0, jnp.sqrt(self.rho_liq * self.h_b**3 / gamma), jnp.inf)
        return jnp.where(self.tau_b > 0, self.tau_b, wave)

    @property
    def s_start(self) -> Float[Array, "*batch"]:
        """Where an impact starts [m]: where liquid is first felt, h_film (0 without a film),
        or with the dynamic bridge max(h_film, h_b) (the liquid gathers from h_b on)."""
        if self.bridge == "dynamic":
            return jnp.maximum(self.h_film, jnp.where(self.Vt > 0, self.h_b, 0.0))
        return self.h_film

    @property
    def k(self) -> Float[Array, "*batch"]:
        """Hertz stiffness 4/3 E_star sqrt(Rs) [N/m^(3/2)]."""
        return 4.0 / 3.0 * self.E_star * jnp.sqrt(self.Rs)

    @property
    def alpha(self) -> Float[Array, "*batch"]:
        """Damping constant that gives restitution `eps` for this contact law."""
        return alpha_from_eps(self.eps, clamp=self.clamp)

    @property
    def g_eff(self) -> Float[Array, "*batch"]:
        """Gravity acting on the gap: g on a plate, 0 in the two-sphere frame."""
        return jnp.zeros_like(self.g) if self.two_spheres else self.g

    @property
    def eta_air_eff(self) -> Float[Array, "*batch"]:
        """Air viscosity acting on the gap (air drag is left out for two spheres)."""
        return jnp.zeros_like(self.eta_air) if self.two_spheres else self.eta_air

    @property
    def v0_visc(self) -> Float[Array, "*batch"]:
        """Viscous velocity scale 6 pi eta Rs^2 / ms [m/s]."""
        return 6.0 * jnp.pi * self.eta * self.Rs**2 / self.ms
