"""Where an impact's solver steps go, and what other clocks and controllers would take.

Steps are a load-free figure: the same on any machine. The contact and the withdrawal are
integrated phase by phase (`phases.run_phase`, the machine's integrator, clocks and events)
over a draw like `bench_impact.py`'s (v_in in [0.05, 2] m/s, the paper's bead; Vt in
[0.01, 0.5], so that every withdrawal has a bridge), each with the shipped clock and with
alternatives, at rtol = atol = 1e-10:

- the contact from touch: `QuarticClock` with c = 1 (shipped) and larger c, and a
  Sundman clock dt / d sigma = (xi + eps)^p, regular wherever the overlap is;
- the withdrawal from s = 0 at eps v_in (where the machine starts it, to ~1e-3):
  `GapClock` (shipped) and the same blended into time once the gap exceeds c s_c,
  dt / d tau = u / (1 + u / c), u = (s + delta) / s_c;
- the controller: diffrax's Dopri8 with its PID controller, as an I controller (its own
  count of the shipped scheme) and with proportional terms;
- for scale: scipy's DOP853 over a harmonic half period and over an undamped Hertz one
  (xi'' = -xi^(3/2), in time) at the same tolerance, its accepted steps and its trial steps
  (from its evaluations, 12 a step).

Steps are trial steps, rejected ones included (the machine's `num_steps`). Each scheme's
outputs are compared with the shipped scheme at rtol = atol = 1e-13: the largest error of
the end speed over v_in and of the duration, relative.

    python benchmarks/bench_steps.py [--n 200]
"""

from __future__ import annotations

import argparse
import dataclasses
import functools

import numpy as np

TOL = 1e-10
REFERENCE_TOL = 1e-13  # the outputs' reference: the shipped scheme, 1000x tighter


def _clocks():
    import jax.numpy as jnp

    from impactsim._model import clocks

    class Sundman(clocks.AbstractClock):
        """dt / d sigma = (xi + eps)^p: the overlap's own clock (the extra is the time)."""

        eps: float = 1e-3
        p: float = 0.75

        def time(self, sigma, extra):
            return extra

        def rates(self, y, args):
            rate = (jnp.maximum(-y[0], 0.0) + self.eps) ** self.p
            return rate, rate

    class BlendedGap(clocks.AbstractClock):
        """`GapClock` that turns into time once (s + delta) / L exceeds c."""

        c: float = 0.3

        def time(self, tau, extra):
            return extra

        def rates(self, y, args):
            coef, scales = args[0], args[1]
            rate = jnp.maximum(y[0], 0.0) + coef.delta / scales.L
            rate = rate / (1.0 + rate / self.c)
            return rate, rate

    return clocks, Sundman, BlendedGap


def _phase_runner(n: int):
    """A function (phase name, phase, integrator=None, tol=TOL) -> (PhaseEnd over the
    draw, the draw's v_in as numpy)."""
    import jax
    import jax.numpy as jnp

    import impactsim as im
    from impactsim._model import laws, phases
    from impactsim._model.machine_state import _overlap_unit

    rng = np.random.default_rng(0)
    v_in = jnp.asarray(rng.uniform(0.05, 2.0, n))
    Vt = jnp.asarray(rng.uniform(0.01, 0.5, n))  # a bridge in every withdrawal

    def one(name, phase, integrator, tol, v, vt):
        params = im.Params().replace(Vt=vt)
        coef = laws.Coefficients.from_params(params)
        if name == "contact":  # from touch
            start, L = (0.0, -v), _overlap_unit(coef, v)
        else:  # the withdrawal, from the plate, at about the speed the contact returns
            start, L = (0.0, params.eps * v), coef.s_c
        kwargs = dict(rtol=tol, atol=tol, max_steps=5000)
        if integrator is not None:
            kwargs["integrator"] = integrator
        return phases.run_phase(phase, *start, coef, L, v, 1e-6 * v, False, **kwargs)

    def run(name, phase, integrator=None, tol=TOL):
        batched = jax.jit(jax.vmap(functools.partial(one, name, phase, integrator, tol)))
        return batched(v_in, Vt), np.asarray(v_in)

    return run


def _row(label, end, reference, v_in):
    steps = np.asarray(end.num_steps)
    dv = np.max(np.abs(np.asarray(end.v) - np.asarray(reference.v)) / v_in)
    dt = np.max(np.abs(np.asarray(end.duration) / np.asarray(reference.duration) - 1.0))
    return f"  {label:<44}{steps.mean():>7.1f}{steps.max():>6d}{dv:>11.1e}{dt:>11.1e}"


def _scipy_references() -> list[str]:
    from scipy.integrate import solve_ivp

    harmonic = solve_ivp(
        lambda t, y: [y[1], -y[0]], (0.0, np.pi), [0.0, 1.0], method="DOP853", rtol=TOL, atol=TOL
    )
    # the undamped Hertz contact from touch at unit speed: back to xi = 0 at t = 3.218
    hertz = solve_ivp(
        lambda t, y: [y[1], -(max(y[0], 0.0) ** 1.5)],
        (0.0, 3.2180),
        [0.0, 1.0],
        method="DOP853",
        rtol=TOL,
        atol=TOL,
    )

    def steps(solution):  # accepted; trial (12 evaluations a step, 2 more to start)
        return f"{len(solution.t) - 1} accepted, {round((solution.nfev - 2) / 12)} trial steps"

    return [
        f"  scipy DOP853, harmonic half period: {steps(harmonic)}",
        f"  scipy DOP853, undamped Hertz half period in time: {steps(hertz)}",
    ]


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=200, help="impacts in the draw")
    args = parser.parse_args(argv)

    import diffrax

    from impactsim._model import phases
    from impactsim._solver.event_integrators import DiffraxDopri8

    clocks, Sundman, BlendedGap = _clocks()
    run = _phase_runner(args.n)
    header = f"  {'':<44}{'steps':>7}{'max':>6}{'|dv|/v_in':>11}{'|d dur|':>11}"
    print(
        f"{args.n} impacts; rtol = atol = {TOL:g}; trial steps, rejected ones included; "
        f"errors against the shipped scheme at {REFERENCE_TOL:g}"
    )

    print("contact, from touch (clamped)")
    print(header)
    contact = phases.CONTACT_CLAMPED
    reference, v_in = run("contact", contact, tol=REFERENCE_TOL)
    print(_row("QuarticClock c = 1 (shipped)", run("contact", contact)[0], reference, v_in))
    for c in (2.0, 4.0, 8.0):
        # near touch t ~ sigma^4 / c: the same first step in time is c^(1/4) longer in sigma
        phase = dataclasses.replace(contact, clock=clocks.QuarticClock(c), h0=0.1 * c**0.25)
        print(_row(f"QuarticClock c = {c:g}", run("contact", phase)[0], reference, v_in))
    for eps, p in ((1e-4, 0.75), (1e-3, 0.75), (1e-2, 0.5)):
        phase = dataclasses.replace(contact, clock=Sundman(eps, p))
        label = f"Sundman (xi + {eps:g})^{p:g}"
        print(_row(label, run("contact", phase)[0], reference, v_in))

    print("withdrawal, from the plate at eps v_in")
    print(header)
    withdrawal = phases.WITHDRAWAL
    reference_w, v_in = run("withdrawal", withdrawal, tol=REFERENCE_TOL)
    print(_row("GapClock (shipped)", run("withdrawal", withdrawal)[0], reference_w, v_in))
    for c in (0.1, 0.3, 1.0, 3.0):
        end = run("withdrawal", dataclasses.replace(withdrawal, clock=BlendedGap(c)))[0]
        print(_row(f"GapClock blended into time at c = {c:g}", end, reference_w, v_in))

    print("controller: diffrax Dopri8, PID (proportional, integral)")
    print(header)
    pid = diffrax.PIDController
    try:
        for pcoeff, icoeff in ((0.0, 1.0), (0.1, 0.9), (0.2, 0.8), (0.3, 0.4)):
            diffrax.PIDController = functools.partial(pid, pcoeff=pcoeff, icoeff=icoeff)
            for name, phase, against in (
                ("contact", contact, reference),
                ("withdrawal", withdrawal, reference_w),
            ):
                end, v_in = run(name, phase, DiffraxDopri8())
                label = f"{name}, ({pcoeff:g}, {icoeff:g})"
                print(_row(label, end, against, v_in))
    finally:
        diffrax.PIDController = pid

    print("for scale")
    for line in _scipy_references():
        print(line)


if __name__ == "__main__":
    main()
