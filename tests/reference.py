"""An independent reference model: the same impact physics with scipy's `solve_ivp`.

Plain numpy and scipy (DOP853 with terminal events), written apart from the JAX code so
that it can check it (tests) and be the baseline it is timed against (benchmarks). It needs
scipy, which the `test` and `bench` extras install. Scalars only: one impact per call.
"""

from __future__ import annotations

import math

import numpy as np

from impactsim import Params

V_FLOOR = 1e-6


def willett_full_force(s, Rb, gamma, V, theta):
    """Willett et al. (2000), appendix eq. A1, as published: F = 2 pi Rb gamma F*, with
    ln F* = f1 - f2 exp(f3 ln S+ + f4 (ln S+)^2), S+ = (s/2) sqrt(Rb / V), x = ln(V / Rb^3);
    at s = 0 its limit exp(f1). Written term by term, apart from the package's table."""
    x, t = math.log(V / Rb**3), theta
    f1 = (
        (-0.44507 + 0.050832 * t - 1.1466 * t**2)
        + (-0.1119 - 0.000411 * t - 0.1490 * t**2) * x
        + (-0.012101 - 0.0036456 * t - 0.01255 * t**2) * x**2
        + (-0.0005 - 0.0003505 * t - 0.00029076 * t**2) * x**3
    )
    f2 = (
        (1.9222 - 0.57473 * t - 1.2918 * t**2)
        + (-0.0668 - 0.1201 * t - 0.22574 * t**2) * x
        + (-0.0013375 - 0.0068988 * t - 0.01137 * t**2) * x**2
    )
    f3 = (
        (1.268 - 0.01396 * t - 0.23566 * t**2)
        + (0.198 + 0.092 * t - 0.06418 * t**2) * x
        + (0.02232 + 0.02238 * t - 0.009853 * t**2) * x**2
        + (0.0008585 + 0.001318 * t - 0.00053 * t**2) * x**3
    )
    f4 = (
        (-0.010703 + 0.073776 * t - 0.34742 * t**2)
        + (0.03345 + 0.04543 * t - 0.09056 * t**2) * x
        + (0.0018574 + 0.004456 * t - 0.006257 * t**2) * x**2
    )
    if s <= 0:
        return 2 * math.pi * Rb * gamma * math.exp(f1)
    ln_s = math.log(s / 2 * math.sqrt(Rb / V))
    return 2 * math.pi * Rb * gamma * math.exp(f1 - f2 * math.exp(f3 * ln_s + f4 * ln_s**2))


def _constants(params: Params, alpha: float | None) -> dict[str, float]:
    f = {name: float(value) for name, value in params.float_fields().items()}
    two = params.geometry == "sphere-sphere"
    R = f["R"]
    m = 4.0 / 3.0 * math.pi * R**3 * f["rho"]
    # in a liquid (buoyancy): the displaced fluid's mass, half of it carried along
    m_f = 4.0 / 3.0 * math.pi * R**3 * f["rho_air"] if params.buoyancy else 0.0
    inertia = m + 0.5 * m_f
    Rs, ms = (R / 2, inertia / 2) if two else (R, inertia)
    Rb = R if params.wall_radius == "R" else 2 * Rs  # YADE takes R at a wall
    V = f["Vt"] * R**3
    Vw = V / Rb**3
    k = 4.0 / 3.0 * f["E_star"] * math.sqrt(Rs)
    bridge = f["Vt"] > 0
    cbrt = Vw ** (1 / 3)
    if params.rupture == "lian":  # Lian, Thornton & Adams (1993), on the volume itself
        s_c = (1 + f["theta"] / 2) * V ** (1 / 3)
    else:  # Willett et al. (2000) eq. 15
        s_c = Rb * (1 + f["theta"] / 2) * (cbrt + 0.1 * cbrt**2)
    full = params.capillary == "willett-full" and bridge
    if full:
        F0 = willett_full_force(0.0, Rb, f["gamma"], V, f["theta"])
    else:
        F0 = 2 * math.pi * Rb * f["gamma"] * math.cos(f["theta"]) if bridge else 0.0
    return dict(
        ms=ms,
        weight=0.0 if two else (m - m_f) * f["g"],
        k=k,
        c_damp=(float(params.alpha) if alpha is None else alpha) * math.sqrt(ms * k),
        F0=F0,
        Rb=Rb,
        u=Rb * math.sqrt(Vw) if bridge else 1.0,
        s_c=s_c,
        visc=6 * math.pi * f["eta"] * Rs**2,
        delta=f["delta"],
        air=0.0 if two else 6 * math.pi * f["eta_air"] * R,
        sn=(f["rho_air"] * 2 * R / f["eta_air"]) if f["eta_air"] > 0 else 0.0,
        h_film=f["h_film"],
        bridge=bridge,
        drag=params.drag,
        bridge_force=(
            (lambda s: willett_full_force(s, Rb, f["gamma"], V, f["theta"])) if full else None
        ),
    )


def _air(c, v):
    force = -c["air"] * v
    Re = c["sn"] * abs(v)
    if c["drag"] == "schiller-naumann":
        force *= 1 + 0.15 * Re**0.687
    elif c["drag"] == "morrison":  # C_D Re / 24, C_D as Morrison (2013) prints it
        force *= morrison_cd(Re) * Re / 24 if Re > 0 else 1.0
    return force


def morrison_cd(Re):
    """Morrison's (2013) drag coefficient of a sphere, as printed (Re < 10^6)."""
    return (
        24 / Re
        + 2.6 * (Re / 5.0) / (1 + (Re / 5.0) ** 1.52)
        + 0.411 * (Re / 2.63e5) ** -7.94 / (1 + (Re / 2.63e5) ** -8.00)
        + 0.25 * (Re / 1e6) / (1 + Re / 1e6)
    )


def _forces(phase, c, s, v):
    """Total force and dissipated power (dry, cap, visc, air) in one phase."""
    f_air = _air(c, v)
    f_cap = f_visc = f_damp = f_el = 0.0
    if phase == "contact":
        xi = max(-s, 0.0)
        f_el = c["k"] * xi**1.5
        f_damp = -c["c_damp"] * xi**0.25 * v
        f_cap = -c["F0"]
    elif phase == "coast":
        f_cap = -c["F0"]
    elif phase == "withdrawal":
        S = max(s, 0.0) / c["u"]
        if c["bridge_force"] is None:
            f_cap = -c["F0"] / (1 + 1.05 * S + 2.5 * S * S)
        else:
            f_cap = -c["bridge_force"](max(s, 0.0))
        f_visc = -c["visc"] * v / (max(s, 0.0) + c["delta"])
    elif phase == "approach":
        f_visc = -c["visc"] * v / (max(s, 0.0) + c["delta"])
    total = f_el + f_damp + f_cap + f_visc + f_air - c["weight"]
    return total, (-f_damp * v, -f_cap * v, -f_visc * v, -f_air * v)


def _run(phase, c, s0, v0, L, V, events, rtol, atol, method="DOP853"):
    from scipy.integrate import solve_ivp

    E = c["ms"] * V**2
    T = L / V

    def rhs(t, y):
        force, power = _forces(phase, c, y[0] * L, y[1] * V)
        return [y[1], force / c["ms"] * T / V, *(p * T / E for p in power)]

    wrapped = []
    for fn, direction in events:

        def ev(t, y, fn=fn):
            return fn(y[0] * L, y[1] * V)

        ev.terminal, ev.direction = True, (1 if direction else -1)
        wrapped.append(ev)

    def solve(dense_output=False):
        return solve_ivp(
            rhs,
            (0.0, 1e6),
            [s0 / L, v0 / V, 0, 0, 0, 0],
            method=method,
            rtol=rtol,
            atol=atol,
            events=wrapped,
            dense_output=dense_output,
        )

    sol = solve()
    fired = [len(te) > 0 for te in sol.t_events]
    if not any(fired):
        raise RuntimeError(f"reference {phase}: no event ({sol.message})")
    i = fired.index(True)
    t_event, y = sol.t_events[i][0], sol.y_events[i][0]
    # solve_ivp only sees sign changes at step ends: a grain that rises just past the first
    # event's surface and turns within one step fires the capture event beyond it. The
    # first event then happened earlier, where the (monotone) rise crossed it.
    first, up = wrapped[0], events[0][1]
    g0, g_event = first(0.0, sol.y[:, 0]), first(t_event, y)
    if i >= 1 and ((g0 <= 0 < g_event) if up else (g0 > 0 >= g_event)):
        from scipy.optimize import brentq

        sol = solve(dense_output=True)  # the same steps, now with their interpolants
        t_event = brentq(lambda t: first(t, sol.sol(t)), 0.0, t_event, xtol=1e-15, rtol=1e-15)
        y, i = sol.sol(t_event), 0
    return y[0] * L, y[1] * V, np.array(y[2:]) * E, t_event * T, i, sol.nfev


def impact_reference(
    params: Params,
    v_in: float,
    rtol: float = 1e-10,
    atol: float = 1e-10,
    alpha: float | None = None,
    method: str = "DOP853",
):
    """One impact by scipy `solve_ivp`; returns a dict like `ImpactResult`.

    `alpha`: the damping constant, if already known (else `params.alpha`). `method`: the
    solver of the approach through the film, DOP853 (explicit, the fastest where the
    problem is not stiff) or a stiff one (Radau, BDF) for a grain creeping through a
    viscous film. The other phases are never stiff and always take DOP853: Radau's dense
    output (a cubic) misplaced the contact's events where the dashpot's xi^(1/4) is not
    smooth (t_contact 35 % off in a random draw).
    """
    c = _constants(params, alpha)
    floor = V_FLOOR * v_in
    tally = {"losses": np.zeros(4), "t": 0.0, "t_contact": 0.0, "nfev": 0}

    def run(phase, s0, v0, L, V, ends, in_contact=False):
        solver = method if phase == "approach" else "DOP853"
        s, v, lo, dt, i, n = _run(phase, c, s0, v0, L, V, ends, rtol, atol, solver)
        tally["losses"] += lo
        tally["t"] += dt
        tally["t_contact"] += dt if in_contact else 0.0
        tally["nfev"] += n
        return s, v, i >= 1  # every phase's later events are captures

    losses = tally["losses"]
    stuck = False
    s, v = 0.0, -v_in
    if c["h_film"] > 0:
        ends = [(lambda s, v: s, False), (lambda s, v: -v - floor, False)]
        s, v, stuck = run("approach", c["h_film"], -v_in, c["h_film"], v_in, ends)
    elastic_out = 0.0
    if not stuck:
        V = abs(v)
        X = (c["ms"] * V**2 / c["k"]) ** 0.4
        pull = c["F0"] + c["weight"]
        xi_rest = (pull / c["k"]) ** (2 / 3)
        omega = math.sqrt(1.5 * c["k"] * math.sqrt(xi_rest) / c["ms"])
        rest_floor = 1e-4 * max(V, math.sqrt(pull * xi_rest / c["ms"]))

        def at_rest(s, v):  # slower than the floor, the force below ms omega floor
            if pull <= 0:  # nothing holds the grain (omega = 0): never at rest
                return 1.0
            xi = max(-s, 0.0)
            force = c["k"] * xi**1.5 + c["c_damp"] * xi**0.25 * -v - pull
            return max(abs(v), abs(force) / (c["ms"] * omega)) - rest_floor

        if params.clamp:

            def release(s, v):
                return c["k"] * (-s) * abs(s) ** 0.25 - c["c_damp"] * v

            ends = [(release, False), (lambda s, v: v, False), (at_rest, False)]
        else:
            ends = [(lambda s, v: s, True), (lambda s, v: v, False), (at_rest, False)]
        s, v, stuck = run("contact", 0.0, v, X, V, ends, in_contact=True)
        xi = max(-s, 0.0)
        stored = 0.4 * c["k"] * xi**2.5
        if stuck:
            elastic_out = stored
        else:
            losses[0] += stored
            if params.clamp and xi > 0:
                ends = [(lambda s, v: s, True), (lambda s, v: v, False)]
                s, v, stuck = run("coast", -xi, v, xi, v, ends, in_contact=True)
    if not stuck and c["bridge"]:
        if v <= floor:
            stuck = True
        else:
            ends = [(lambda s, v: s - c["s_c"], True), (lambda s, v: v - floor, False)]
            s, v, stuck = run("withdrawal", 0.0, v, c["s_c"], v_in, ends)
    if not stuck:
        s = c["s_c"] if c["bridge"] else 0.0
    E_in = 0.5 * c["ms"] * v_in**2 + c["weight"] * c["h_film"]
    E_out = 0.5 * c["ms"] * v**2 + c["weight"] * s + elastic_out
    return dict(
        v_out=0.0 if stuck else v,
        E_in=E_in,
        E_out=E_out,
        loss_dry=losses[0],
        loss_cap=losses[1],
        loss_visc=losses[2],
        loss_air=losses[3],
        t_contact=tally["t_contact"],
        t_end=tally["t"],
        stuck=stuck,
        nfev=tally["nfev"],
    )


def dynamic_impact_reference(params: Params, v_in: float, rtol: float = 1e-11, atol=1e-11):
    """One impact with the dynamic bridge by scipy, written apart from the package's: the
    bridge volume is a state of the ODE, dV/dt = (Vt - V) / tau_b while s < h_b (the
    package uses its closed form in the time within reach), every phase one `solve_ivp`
    over (s, v, V / Vt, losses) from s = max(h_film, h_b), lubrication where s < h_film.
    Sphere-plate, clamped contact; returns a dict like `ImpactResult`."""
    from scipy.integrate import solve_ivp

    assert params.geometry == "sphere-plate" and params.clamp and params.rupture == "willett"
    c = _constants(params, None)
    f = {name: float(value) for name, value in params.float_fields().items()}
    R, Vt, theta = f["R"], f["Vt"], f["theta"]
    h_b = R * math.sqrt(Vt / math.pi)
    tau = f["tau_b"] if f["tau_b"] > 0 else math.sqrt(f["rho_liq"] * h_b**3 / f["gamma"])
    Rb, h_film = c["Rb"], c["h_film"]
    floor = V_FLOOR * v_in

    def bridge_at(fraction):  # Willett's decay length and rupture gap at V = fraction Vt
        Vw = fraction * Vt * R**3 / Rb**3
        cbrt = Vw ** (1 / 3)
        return Rb * math.sqrt(Vw), Rb * (1 + theta / 2) * (cbrt + 0.1 * cbrt**2)

    def rhs(t, y, phase):
        s, v, fraction = y[0], y[1], max(y[2], 1e-30)
        local = dict(c)
        local["u"] = bridge_at(fraction)[0]
        if phase == "approach" and not s < h_film:
            local["visc"] = 0.0  # above the film: gravity and air only
        force, power = _forces(phase, local, s, v)
        grow = (1.0 - y[2]) / tau if s < h_b else 0.0
        return [v, force / c["ms"], grow, *power]

    state = {"y": [max(h_film, h_b), -v_in, 0.0, 0, 0, 0, 0], "t": 0.0, "t_contact": 0.0}

    def run(phase, events, in_contact=False, scale=1.0):
        wrapped = []
        for fn, up in events:

            def ev(t, y, *phase, fn=fn):
                return fn(y)

            ev.terminal, ev.direction = True, (1 if up else -1)
            wrapped.append(ev)
        sol = solve_ivp(
            rhs, (0.0, 1e3), state["y"], args=(phase,), method="DOP853", rtol=rtol,
            atol=[atol * scale, atol * v_in, atol, *[atol * c["ms"] * v_in**2] * 4],
            events=wrapped, max_step=1e-2,
        )  # fmt: skip
        fired = [len(te) > 0 for te in sol.t_events]
        i = fired.index(True)
        state["y"] = list(sol.y_events[i][0])
        state["t"] += sol.t_events[i][0]
        state["t_contact"] += sol.t_events[i][0] if in_contact else 0.0
        return i

    stuck = False
    if state["y"][0] > 0:
        stuck = run("approach", [(lambda y: y[0], False), (lambda y: -y[1] - floor, False)],
                    scale=state["y"][0]) >= 1  # fmt: skip
    stored = 0.0
    if not stuck:
        X = (c["ms"] * v_in**2 / c["k"]) ** 0.4

        def release(y):
            return c["k"] * (-y[0]) * abs(y[0]) ** 0.25 - c["c_damp"] * y[1]

        stuck = run("contact", [(release, False), (lambda y: y[1], False)], True, X) >= 1
        xi = max(-state["y"][0], 0.0)
        stored = 0.4 * c["k"] * xi**2.5
        if not stuck:
            state["y"][3] += stored
            if xi > 0:
                ends = [(lambda y: y[0], True), (lambda y: y[1], False)]
                stuck = run("coast", ends, True, X) >= 1
    if not stuck and Vt > 0:
        ends = [
            (lambda y: y[0] - bridge_at(max(y[2], 1e-30))[1], True),
            (lambda y: y[1] - floor, False),
        ]
        stuck = run("withdrawal", ends, scale=c["s_c"]) >= 1
    s, v = state["y"][0], state["y"][1]
    losses = state["y"][3:7]
    E_in = 0.5 * c["ms"] * v_in**2 + c["weight"] * max(h_film, h_b)
    return dict(
        v_out=0.0 if stuck else v,
        E_in=E_in,
        E_out=0.5 * c["ms"] * v**2 + c["weight"] * s + (stored if stuck else 0.0),
        loss_dry=losses[0],
        loss_cap=losses[1],
        loss_visc=losses[2],
        loss_air=losses[3],
        t_contact=state["t_contact"],
        t_end=state["t"],
        s_end=s,
        fraction=state["y"][2],
        stuck=stuck,
    )
