"""A drop seen by a camera: frames inside impacts and flights, against the phase machine."""

import math
import warnings

import jax.numpy as jnp
import numpy as np
import pytest

import impactsim as im
from impactsim._experiment.drop import drop_program, prepare_drop
from impactsim._experiment.trajectory import SEGMENTS, _sample, trajectory
from impactsim._model.impact import SEGMENT_PHASES
from impactsim._model.laws import Coefficients

BOUNCES = 12
FILM = im.Params(h_film=2e-5)  # a 20 um film: the impact has all four phases


def test_sampled_phases_end_where_the_next_one_starts():
    """Integrating each phase's force law in time (diffrax, SaveAt) from its start for its
    duration lands on the next phase's start state, and the withdrawal on rupture: the
    trajectory sampler and the event-driven phase machine agree."""
    p = FILM
    d, seg = drop_program(*prepare_drop(p, 0.02, BOUNCES, im.SolverOptions(), "auto", True))
    assert float(jnp.max(jnp.abs(d.ledger_residual))) < 1e-9  # a wet drop with a film
    coef = Coefficients.from_params(p)
    seg = {k: np.asarray(v) for k, v in seg.items()}
    for n in range(int(d.num_impacts) - 1):  # the bouncing impacts
        active = [i for i in range(4) if seg["active"][n, i]]
        assert active == [0, 1, 2, 3]
        ends = []
        for i in active:
            s0, v0, L, V = (float(seg[k][n, i]) for k in ("s0", "v0", "L", "V"))
            duration = seg["duration"][n, i : i + 1]
            s, v = _sample(SEGMENT_PHASES[i].law, coef, s0, v0, L, V, duration, im.SolverOptions())
            ends.append((float(s[0]), float(v[0]), L, V))
        starts = [(float(seg["s0"][n, i]), float(seg["v0"][n, i])) for i in active[1:]]
        starts.append((float(p.s_c), float(d.impacts.v_out[n])))
        for (s_end, v_end, L, V), (s_next, v_next) in zip(ends, starts):
            assert abs(s_end - s_next) < 1e-7 * L
            assert abs(v_end - v_next) < 1e-7 * V
        start_times = seg["start"][n, active]
        np.testing.assert_allclose(
            np.diff(start_times), seg["duration"][n, active[:-1]], rtol=1e-12
        )
        total = start_times[-1] + seg["duration"][n, active[-1]]
        assert total == pytest.approx(float(d.impacts.t_end[n]), rel=1e-12)


@pytest.fixture(scope="module")
def paper_camera():
    return trajectory(im.Params(), 0.02, BOUNCES)


def test_camera_frames_of_the_paper_drop(paper_camera):
    p = im.Params()
    traj = paper_camera
    t, s, E, kind = (np.asarray(x) for x in (traj.t, traj.s, traj.E, traj.segment))
    d = traj.drop
    n = int(d.num_impacts)
    np.testing.assert_allclose(np.diff(t), 1 / 491.3, rtol=1e-9)
    assert t[0] == 0.0 and s[0] == pytest.approx(0.02, rel=1e-15)
    # the record ends at the capture, with the grain where it was caught
    t_capture = float(d.t_impact[n - 1] + d.impacts.t_end[n - 1])
    assert t[-1] <= t_capture < t[-1] + 1 / 491.3
    assert SEGMENTS[kind[0]] == "flight"
    # between apex k and apex k+1 the energy lies between the two (air only takes)
    E_apex, t_apex = np.asarray(d.E), np.asarray(d.t_apex)
    m, g = float(p.m), float(p.g)
    for k in range(n - 1):
        inside = (t >= t_apex[k]) & (t <= t_apex[k + 1]) & (kind == 1)
        before = inside & (t < float(d.t_impact[k]))
        after = inside & (t > float(d.t_impact[k] + d.impacts.t_end[k]))
        assert np.all(E[before] <= E_apex[k] * (1 + 1e-12))
        assert np.all(E[before] >= E_apex[k] - float(d.loss_air_fall[k]) * (1 + 1e-9))
        assert np.all(E[after] >= E_apex[k + 1] * (1 - 1e-12))
        assert np.all(s[inside] <= E_apex[k] / (m * g) * (1 + 1e-12))
    assert np.all(s > -1e-5) and np.all(s <= 0.02)


def test_fast_camera_sees_the_apexes_and_the_withdrawal():
    p = im.Params()
    fps = 2e4
    traj = trajectory(p, 0.02, BOUNCES, fps=fps, t0=-0.001)
    t, s, v, kind = (np.asarray(x) for x in (traj.t, traj.s, traj.v, traj.segment))
    d = traj.drop
    assert np.all(s[t < 0] == 0.02) and np.all(kind[t < 0] == SEGMENTS.index("rest"))
    E_apex, t_apex = np.asarray(d.E), np.asarray(d.t_apex)
    m, g = float(p.m), float(p.g)
    for k in range(1, int(d.num_impacts)):
        near = np.abs(t - t_apex[k]) < 1.5 / fps
        # the nearest frame is within dt / 2 of the apex: g (dt / 2)^2 / 2 below it
        assert 0 <= E_apex[k] / (m * g) - s[near].max() <= g / (8 * fps**2) * 1.0001
    assert np.all(kind[t >= 0] != SEGMENTS.index("rest"))  # no gaps between segments
    assert SEGMENTS[kind[-1]] == "captured" or t[-1] < float(d.t_apex[-1])
    withdrawal = kind == SEGMENTS.index("withdrawal")
    assert withdrawal.sum() > 20
    assert np.all((s[withdrawal] >= 0) & (s[withdrawal] <= float(p.s_c)))
    # frames are continuous: no jump beyond what the speed allows
    jump = np.abs(np.diff(s))
    allowed = np.maximum(np.abs(v[1:]), np.abs(v[:-1])) / fps + 0.5 * g / fps**2
    assert np.all(jump <= allowed * 1.01 + 1e-6)


def test_trajectory_rejects_bad_input():
    with pytest.raises(ValueError, match="fps"):
        trajectory(im.Params(), 0.02, BOUNCES, fps=0.0)
    with pytest.raises(ValueError, match="t0"):
        trajectory(im.Params(), 0.02, BOUNCES, t0=float("inf"))


@pytest.mark.slow
@pytest.mark.parametrize("noise", [5e-6, 10e-6])
def test_apex_energies_cover_the_simulated_drop(paper_camera, noise):
    """SYNTHETIC records: the paper drop at 491.3 frames/s plus Gaussian position noise.
    Over many seeds every apex energy lies within its reported standard error ~68% of the
    time (binomial tolerance, 3 sigma) and the mean has no bias beyond 0.5%."""
    p = im.Params()
    t, s = np.asarray(paper_camera.t), np.asarray(paper_camera.s)
    d = paper_camera.drop
    n_apex = int(d.num_impacts)  # the release and the apexes before the capture
    true_E, true_t = np.asarray(d.E)[:n_apex], np.asarray(d.t_apex)[:n_apex]
    seeds = 300
    rng = np.random.default_rng(17)
    E = np.full((seeds, n_apex), np.nan)
    sigma = np.full_like(E, np.nan)
    for i in range(seeds):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # a low last flight may be too short: skipped
            fits = im.fit_flights(t, s + noise * rng.standard_normal(t.shape), p)
        for f in fits:
            k = int(np.argmin(np.abs(true_t - f.t_a)))
            assert abs(true_t[k] - f.t_a) < 2e-3  # each fit belongs to one apex
            E[i, k], sigma[i, k] = f.E, f.sigma_E
    found = np.isfinite(E)
    assert found[:, :3].all()  # the release and the two high bounces are always fitted
    z = (E - true_E) / sigma
    covered = np.abs(z[found]) <= 1.0
    target = math.erf(1 / math.sqrt(2))
    assert abs(covered.mean() - target) <= 3 * math.sqrt(target * (1 - target) / covered.size)
    for k in range(n_apex):
        column = np.abs(z[found[:, k], k]) <= 1.0
        if column.size >= 100:
            tol = 3 * math.sqrt(target * (1 - target) / column.size)
            assert abs(column.mean() - target) <= tol, (k, column.mean())
            bias = np.mean(E[found[:, k], k]) / true_E[k] - 1
            assert abs(bias) < 5e-3, (k, bias)


def test_acoustic_method_on_the_simulated_drop(paper_camera):
    """from_bounce_times on the drop's own impact instants. Dry: each interval includes the
    ~10 us impact, booked as flight, so E ~ T^2 comes out high by 2 t_impact / T to first
    order. Wet: biased low (the grain leaves the contact faster than a free flight of the
    same apex and is slowed by the bridge, so it crosses 0 < s < s_c sooner), more so for
    the lower bounces."""
    dry_p = im.Params(Vt=0.0)
    dry = im.drop(dry_p, 0.02, BOUNCES)
    n = int(dry.num_impacts)
    times = np.asarray(dry.t_impact)[:n]
    bias = im.from_bounce_times(times, dry_p) / np.asarray(dry.E)[1:n] - 1
    expected = 2 * np.asarray(dry.impacts.t_end)[: n - 1] / np.diff(times)
    np.testing.assert_allclose(bias, expected, rtol=0.02)
    wet = paper_camera.drop
    n = int(wet.num_impacts)
    E = im.from_bounce_times(np.asarray(wet.t_impact)[:n], im.Params())
    deficit = 1 - E / np.asarray(wet.E)[1:n]
    # the numbers quoted in from_bounce_times' docstring and the README
    np.testing.assert_allclose(deficit, [7.2e-4, 3.8e-3, 7.6e-2], rtol=0.05)
