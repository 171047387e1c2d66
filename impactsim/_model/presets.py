"""Named presets for the sphere-wall conventions of the common DEM codes.

The codes that model a wet contact with Willett's force disagree on two things at a wall,
and a user comparing with one of them needs the same choice:

- Willett's sphere radius Rb at a wall: two equal spheres of radius R have Rb = R; a sphere
  at a wall is, by the Derjaguin approximation, a sphere of twice its radius against its
  mirror image, Rb = 2R (impactsim, MercuryDPM). YADE takes the sphere's own R, which halves
  the force at contact F0 = 2 pi Rb gamma cos(theta) and changes Willett's volume V / Rb^3.
- The rupture distance: Willett et al.'s (2000) eq. 15, or Lian, Thornton & Adams's (1993)
  (1 + theta/2) V^(1/3) (MercuryDPM).

What a preset does not change: each code's other terms (YADE has no bridge force in overlap,
and a constant dashpot for the liquid; MercuryDPM cuts its lubrication at R/100 and applies
it in both directions). A preset reproduces the force and the rupture those codes use, not
their whole contact model; docs/model.md (section 3) lists the conventions.
"""

from __future__ import annotations

import types

from .params import Params

DEM_PRESETS = types.MappingProxyType(
    {
        # Willett's radius 2R at a wall and his rupture distance (eq. 15): the default
        "impactsim": {"wall_radius": "2R", "rupture": "willett", "capillary": "willett"},
        # MercuryDPM's LiquidBridgeWilletInteraction: 2R at a wall, Lian's rupture
        "mercurydpm": {"wall_radius": "2R", "rupture": "lian", "capillary": "willett"},
        # YADE's ViscElCapPM, Willett_analytic: R at a wall, Willett's rupture at R
        "yade": {"wall_radius": "R", "rupture": "willett", "capillary": "willett"},
        # YADE's Willett_numeric: the same, with Willett's full numerical fit of the force
        "yade-numeric": {"wall_radius": "R", "rupture": "willett", "capillary": "willett-full"},
    }
)


def dem_preset(name: str, params: Params | None = None, **changes) -> Params:
    """`params` (default `Params()`) with the bridge conventions of the DEM code `name`.

    **Arguments:**

    - `name`: one of `DEM_PRESETS`: `"impactsim"`, `"mercurydpm"`, `"yade"`,
      `"yade-numeric"`.
    - `params`: the parameters to start from (its geometry must be sphere-plate: the
      presets differ only at a wall).
    - `changes`: further fields to change, as in `Params.replace`.

    **Returns:** a `Params`.
    """
    if name not in DEM_PRESETS:
        raise ValueError(f"unknown DEM preset {name!r}; known: {sorted(DEM_PRESETS)}")
    params = Params() if params is None else params
    if params.geometry != "sphere-plate":
        raise ValueError(
            "the DEM presets differ only at a wall: they need geometry='sphere-plate', "
            f"got {params.geometry!r}"
        )
    return params.replace(**{**DEM_PRESETS[name], **changes})
