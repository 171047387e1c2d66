"""The phase machine (all phases in one loop) against the phases integrated one by one.

The machine's field is written out for speed (one reciprocal for three denominators, terms
switched by data); here it is held to the force laws and clocks of `phases`, term by term,
and the whole impact to the phase-by-phase program (`backend="rk-phases"`), which shares
only the step and the event location with it.
"""

import re

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import impactsim as im
from impactsim._model import clocks, laws, machine_field, phases
from impactsim._model.conditions import REST_FLOOR
from impactsim._model.impact import SEGMENT_PHASES, _impact_floats, impact_with_segments

CLAMPED = (phases.APPROACH, phases.CONTACT_CLAMPED, phases.COAST, phases.WITHDRAWAL)
OUTPUTS = ("v_out", "E_out", "loss_dry", "loss_cap", "loss_visc", "loss_air", "t_contact")


def _states(rng, n, in_contact):
    s = rng.uniform(-2.0, -0.01, n) if in_contact else rng.uniform(0.0, 1.5, n)
    v = rng.uniform(-1.5, 1.5, n)
    extra = rng.uniform(0.0, 3.0, n)
    losses = rng.uniform(0.0, 0.1, (n, 4))
    return np.column_stack([s, v, losses, extra])


@pytest.mark.parametrize("capillary", ["willett", "willett-full"])
@pytest.mark.parametrize("clamp", [True, False])
@pytest.mark.parametrize("number", range(4))
def test_field_and_events_equal_each_phase_law(number, clamp, capillary):
    """At random states, in wet and dry contacts with a film, with each bridge force: the
    machine's field and event conditions are those of the phase (its law, clock and
    events), to rounding."""
    params = im.Params(h_film=20e-6, eta=0.05, clamp=clamp, capillary=capillary)
    phase = CLAMPED[number] if clamp or number != 1 else phases.CONTACT_UNCLAMPED
    coef = laws.Coefficients.from_params(params)
    L, V, v_floor = jnp.asarray(3e-6), jnp.asarray(0.4), jnp.asarray(1e-6)
    scales = clocks.Scales.of(L, V, coef.ms)
    switches = machine_field._switches(jnp.asarray(number), L, V, coef, clamp)
    reference = phases.scaled_field(phase.law, phase.clock)
    rng = np.random.default_rng(number)
    for y in _states(rng, 50, in_contact=number in (1, 2)):
        y = jnp.asarray(y)
        expected = reference(y if phase.clock.extra else y[:6], (coef, scales))
        got = machine_field._field(y, (switches, coef))
        if not phase.clock.extra:  # the machine carries the time as a seventh component
            assert float(got[6]) == 1.0
            got = got[:6]
        np.testing.assert_allclose(
            got, expected, rtol=1e-13, atol=1e-13 * float(jnp.max(jnp.abs(expected)))
        )
        conditions = machine_field._conditions(y, (switches, coef), v_floor)
        # the contact's only floor is `at_rest`'s, REST_FLOOR of its speed unit
        floor = REST_FLOOR * V if number == 1 else v_floor
        for i, (condition, up) in enumerate(zip(phase.conditions, phase.directions)):
            value = condition(y[0] * L, y[1] * V, coef, floor)
            assert float(conditions[i]) == pytest.approx(float(value), rel=1e-14, abs=1e-20)
            assert bool(switches.up if i == 0 else False) == up
        for i in range(len(phase.conditions), 3):  # a phase without a third event
            assert float(conditions[i]) > 0


@pytest.mark.parametrize("capillary", ["willett", "willett-full"])
@pytest.mark.parametrize("clamp", [True, False])
@pytest.mark.parametrize("number", range(4))
def test_field_jvp_equals_jax_jvp(number, clamp, capillary):
    """The field's written-out JVP (`machine_field_jvp`) against JAX's JVP of the same field
    (`_field_terms`), at random states, with tangents on the state and on every float
    coefficient, on the state alone and on the coefficients alone (symbolic zeros for the
    rest), in every phase, with each bridge force and two drag laws."""
    drag = "stokes" if capillary == "willett" else "schiller-naumann"
    params = im.Params(
        h_film=20e-6, eta=0.05, clamp=clamp, capillary=capillary, theta=0.3, drag=drag
    )
    coef = laws.Coefficients.from_params(params)
    L, V = jnp.asarray(3e-6), jnp.asarray(0.4)
    args = (machine_field._switches(jnp.asarray(number), L, V, coef, clamp), coef)
    floats, static = eqx.partition(args, eqx.is_inexact_array)

    def written(y, floats):
        return machine_field._field_written(y, eqx.combine(floats, static))

    def by_jax(y, floats):
        return machine_field._field_terms(y, eqx.combine(floats, static))["value"]

    def jvps(field, y, t_y, t_floats):
        """The value, and the JVP along the state and coefficients, the state alone and the
        coefficients alone (the other's tangent a symbolic zero)."""
        return (
            field(y, floats),
            jax.jvp(field, (y, floats), (t_y, t_floats))[1],
            jax.jvp(lambda y: field(y, floats), (y,), (t_y,))[1],
            jax.jvp(lambda f: field(y, f), (floats,), (t_floats,))[1],
        )

    rng = np.random.default_rng(10 + number)
    n = 20
    ys = jnp.asarray(_states(rng, n, in_contact=number in (1, 2)))
    t_ys = jnp.asarray(rng.normal(size=(n, 7)))
    t_floats = jax.tree.map(lambda a: jnp.asarray(rng.normal(size=(n, *np.shape(a)))) * a, floats)
    got = jax.vmap(lambda *x: jvps(written, *x))(ys, t_ys, t_floats)
    expected = jax.vmap(lambda *x: jvps(by_jax, *x))(ys, t_ys, t_floats)
    np.testing.assert_array_equal(got[0], expected[0])
    for case, g, e in zip(("both", "state", "coefficients"), got[1:], expected[1:]):
        scale = jnp.max(jnp.abs(e), axis=1, keepdims=True)  # per state
        excess = jnp.abs(g - e) - (1e-11 * jnp.abs(e) + 1e-13 * scale)
        assert float(jnp.max(excess)) <= 0.0, (case, float(jnp.max(jnp.abs(g - e) / scale)))


@pytest.mark.parametrize("capillary", ["willett", "willett-full"])
@pytest.mark.parametrize("number", range(4))
def test_the_field_reads_only_its_declared_components(number, capillary):
    """`machine_field.FIELD_READS` (the motion, which the machine holds apart from the
    losses) is what the field depends on: at random states of every phase, with either
    bridge law and drag, its Jacobian (by JAX, through `_field_terms`) is exactly zero in
    every other column, and each declared column is nonzero in some phase."""
    drag = "stokes" if capillary == "willett" else "schiller-naumann"
    params = im.Params(h_film=20e-6, eta=0.05, capillary=capillary, drag=drag)
    coef = laws.Coefficients.from_params(params)
    L, V = jnp.asarray(3e-6), jnp.asarray(0.4)
    args = (machine_field._switches(jnp.asarray(number), L, V, coef, False), coef)
    ys = jnp.asarray(_states(np.random.default_rng(20 + number), 20, number in (1, 2)))
    jacobians = jax.vmap(jax.jacfwd(lambda y: machine_field._field_terms(y, args)["value"]))(ys)
    unread = [i for i in range(7) if i not in machine_field.FIELD_READS]
    np.testing.assert_array_equal(jacobians[:, :, unread], 0.0)
    read = np.abs(np.asarray(jacobians[:, :, list(machine_field.FIELD_READS)])).max(axis=(0, 1))
    # the gap is read out of the coast (whose pull is constant), the clock's extra in the
    # contact only (its quartic clock)
    expected = [number != 2, True, number == 1]
    assert list(read > 0) == expected, read


def test_the_machine_holds_the_fields_motion_apart_from_its_losses():
    """The machine's state `(motion, losses)` is the field's 7 components split at
    FIELD_READS (and back, exactly); `_machine_field` (the written JVP, its tangent split
    behind `_held`) is JAX's JVP of the plain field, split: tangents on the state and on
    every coefficient, at random states of every phase, and the motion's Jacobian alone by
    `jacfwd` (where the losses' tangent is never formed)."""
    y7 = jnp.arange(7.0)
    motion, losses = machine_field._split(y7)
    np.testing.assert_array_equal(motion, np.asarray(machine_field.FIELD_READS, float))
    np.testing.assert_array_equal(losses, [2.0, 3.0, 4.0, 5.0])
    np.testing.assert_array_equal(machine_field._full((motion, losses)), y7)
    coef = laws.Coefficients.from_params(im.Params(h_film=20e-6, eta=0.05))
    floats, static = eqx.partition(coef, eqx.is_inexact_array)
    rng, L, V = np.random.default_rng(3), jnp.asarray(3e-6), jnp.asarray(0.4)
    for number in range(4):
        switches = machine_field._switches(jnp.asarray(number), L, V, coef, False)
        for y in _states(rng, 3, number in (1, 2)):
            y = jnp.asarray(y)
            t_y = jnp.asarray(rng.normal(size=7))
            t_floats = jax.tree.map(lambda x: jnp.asarray(rng.normal(size=x.shape)) * x, floats)

            def split_field(y, floats, switches=switches):
                args = (switches, eqx.combine(floats, static))
                return machine_field._machine_field(machine_field._split(y), args)

            def field(y, floats, switches=switches):
                args = (switches, eqx.combine(floats, static))
                return machine_field._split(machine_field._field_plain(y, args))

            got = jax.jvp(split_field, (y, floats), (t_y, t_floats))
            expected = jax.jvp(field, (y, floats), (t_y, t_floats))
            got_motion = jax.jacfwd(lambda y, f=floats: split_field(y, f)[0])(y)
            expected_motion = jax.jacfwd(lambda y, f=floats: field(y, f)[0])(y)
            for e, g in [*zip(expected, got), ([expected_motion], [got_motion])]:
                _assert_parts_close(g, e)


def _assert_parts_close(got, expected):
    """As `test_field_jvp_equals_jax_jvp` holds a field's values: each part's components to
    1e-11 of themselves and 1e-13 of the largest over all the parts (the state's 7)."""
    scale = max(float(jnp.max(jnp.abs(part))) for part in expected)
    for e, g in zip(expected, got):
        np.testing.assert_array_less(jnp.abs(g - e), 1e-11 * jnp.abs(e) + 1e-13 * scale + 1e-300)


def test_a_jacobian_of_the_rebound_speed_carries_no_tangent_of_the_losses():
    """d v_out / d (eps, Vt, delta) over a batch of 3 compiles to loops that carry no
    tangent of the losses: the motion's (f64[3 members, 3 tangents, 3]) but neither the
    losses' (f64[3, 3, 4]) nor a whole state's (f64[3, 3, 7], as before the state was
    split). Nothing reads them, and the machine holds them apart so that XLA can drop them.
    The program that JAX hands to XLA still carries them (the check can fail)."""
    params = im.Params()

    def jacobian(v):
        def v_out(eps, Vt, delta):
            return im.impact(params.replace(eps=eps, Vt=Vt, delta=delta), v).v_out

        return jax.jacfwd(v_out, argnums=(0, 1, 2))(params.eps, params.Vt, params.delta)

    lowered = jax.jit(jax.vmap(jacobian)).lower(jnp.asarray([0.3, 0.6, 0.9]))
    handed = [line for line in lowered.as_text().splitlines() if "stablehlo.while" in line]
    assert any("tensor<3x3x4xf64>" in line for line in handed)
    compiled = lowered.compile().as_text().splitlines()
    carried = [line.split(" while(")[0] for line in compiled if " while(" in line]
    assert any("f64[3,3,3]" in line for line in carried)
    assert not any(re.search(r"f64\[3,3,[47]\]", line) for line in carried)


def _draw(rng):
    """Wide but physical parameters (a film for half of them), and an impact speed."""
    film = rng.uniform() < 0.5
    params = im.Params(
        R=10 ** rng.uniform(-4.3, -2.5),
        eps=rng.uniform(0.3, 1.0),
        Vt=0.0 if rng.uniform() < 0.2 else 10 ** rng.uniform(-3, -0.3),
        eta=10 ** rng.uniform(-3, -1),
        delta=10 ** rng.uniform(-8, -5),
        h_film=10 ** rng.uniform(-6, -4.5) if film else 0.0,
        clamp=bool(rng.uniform() < 0.7),
    )
    return params, 10 ** rng.uniform(-1.5, 0.3)


@pytest.mark.parametrize("seed", range(3))
def test_machine_equals_phase_by_phase_over_random_impacts(seed):
    rng = np.random.default_rng(100 + seed)
    seen = set()
    for _ in range(6):
        params, v = _draw(rng)
        one = im.impact(params, v, throw=False)
        other = im.impact(params, v, backend="rk-phases", throw=False)
        assert int(one.result._value) == int(other.result._value)
        if int(one.result._value) != 0:
            continue
        assert bool(one.stuck) == bool(other.stuck)
        seen.add(bool(one.stuck))
        for name in OUTPUTS:
            a, b = float(getattr(one, name)), float(getattr(other, name))
            assert a == pytest.approx(b, rel=1e-8, abs=1e-9 * float(one.E_in)), (name, params, v)
        assert abs(float(one.ledger_residual)) < 1e-8


def test_segments_equal_phase_by_phase():
    """The phases as segments (what trajectories are sampled from)."""
    params = im.Params(h_film=20e-6, eta=0.02)
    _, seg = impact_with_segments(params, 0.5)
    _, expected = _impact_floats(params, 0.5, im.SolverOptions(backend="rk-phases"), segments=True)
    active = np.asarray(seg["active"]) > 0
    np.testing.assert_array_equal(active, np.asarray(expected["active"]) > 0)
    assert active.sum() == len(SEGMENT_PHASES)  # approach, contact, coast, withdrawal
    for key in ("start", "s0", "v0", "L", "V", "duration"):
        np.testing.assert_allclose(seg[key][active], expected[key][active], rtol=1e-8, atol=1e-15)


def test_batch_members_in_different_phases_equal_single_runs():
    """Under vmap the members run their phases out of step (film or none, capture or
    rebound, dry or wet): each equals its own run."""
    rng = np.random.default_rng(7)
    n = 16
    h_film = jnp.asarray(np.where(rng.uniform(size=n) < 0.5, 20e-6, 0.0))
    Vt = jnp.asarray(np.where(rng.uniform(size=n) < 0.3, 0.0, rng.uniform(0.01, 0.3, n)))
    v = jnp.asarray(rng.uniform(0.02, 1.0, n))
    base = im.Params(eta=0.02)

    def run(h, vt, speed):
        return im.impact(base.replace(h_film=h, Vt=vt), speed)

    batch = jax.jit(jax.vmap(run))(h_film, Vt, v)
    assert 0 < int(batch.stuck.sum()) < n
    same_steps = 0
    for i in range(n):
        one = run(float(h_film[i]), float(Vt[i]), float(v[i]))
        # The batched and the scalar program round differently (vectorised and scalar
        # math functions differ in the last bit), and about one member in three then takes
        # a step more or less (an accept decision at the tolerance's edge): with the same
        # steps the two agree to rounding, with other steps to the solver's tolerance
        # (measured: 1e-12 and 1.1e-12 relative in v_out, with either XLA code generator)
        same = int(batch.num_steps[i]) == int(one.num_steps)
        same_steps += same
        rel = 1e-12 if same else 1e-10
        for name in OUTPUTS:
            assert float(getattr(batch, name)[i]) == pytest.approx(
                float(getattr(one, name)), rel=rel, abs=rel * float(one.E_in)
            ), (i, name, same)
        # a sum of phase durations: rounding of the batched program shows at ~1e-12
        assert float(batch.t_end[i]) == pytest.approx(float(one.t_end), rel=1e-10)
    assert same_steps >= n // 2


@pytest.mark.parametrize(
    ("params", "v"),
    [(im.Params(), 0.4), (im.Params(eps=0.7), 0.5), (im.Params(Vt=0.0, eta=0.05), 0.4)],
)
def test_derivatives_equal_phase_by_phase(params, v):
    """Where both take the same steps (the same discrete scheme), the same derivatives.

    Where the step sequences differ by a step, derivatives of the discrete solutions differ
    by up to ~1e-5 relative (the step controller bounds the error of the solution, not of
    its derivatives): the same spread the phase-by-phase program shows between rtol 1e-10
    and 1e-11. So this compares the cases that step alike, and checks that they do.
    """
    fields = ("eps", "Vt", "delta", "eta", "gamma")

    def outputs(x, backend):
        p = params.replace(**dict(zip(fields, x)))
        hit = im.impact(p, v, backend=backend)
        return jnp.stack([hit.v_out, hit.loss_dry, hit.loss_cap, hit.t_end])

    x = jnp.asarray([float(getattr(params, f)) for f in fields])
    steps = [int(im.impact(params, v, backend=b).num_steps) for b in ("rk", "rk-phases")]
    assert steps[0] == steps[1]
    one = jax.jacfwd(lambda x: outputs(x, "rk"))(x) * x
    other = jax.jacfwd(lambda x: outputs(x, "rk-phases"))(x) * x
    scale = jnp.max(jnp.abs(other), axis=1, keepdims=True)
    np.testing.assert_allclose(one / scale, other / scale, rtol=0, atol=1e-9)
