"""Segmentation of camera records the package did not make: random frame phases and rates,
records that start at rest, mid-fall or mid-flight, dropped frames, single-frame outliers
and lost tracks, 5-20 um of noise. Every record here is SYNTHETIC: drag-free flights between
instantaneous impacts (restitution E_next = e^2 E_n), written out independently of the
package, fitted with `eta_air = 0` so that the flight model is exact."""

import math
import warnings

import numpy as np
import pytest

import impactsim as im

G = 9.81
# 68.3 % coverage: accepted within 3 binomial sd of the number of flights
COVERED = 0.683


def _bounces(h0, e, t_release, t_end):
    """(apex heights, apex times, impact times) of a drag-free drop from h0 released at
    t_release, each rebound with restitution e, until t_end."""
    heights, apexes, impacts = [h0], [t_release], []
    t = t_release + math.sqrt(2 * h0 / G)
    while t < t_end and heights[-1] > 2e-5:  # then at rest (the bounces converge in time)
        impacts.append(t)
        h = e * e * heights[-1]
        rise = math.sqrt(2 * h / G)
        heights.append(h)
        apexes.append(t + rise)
        t += 2 * rise
    return np.array(heights), np.array(apexes), np.array(impacts)


def _gap(t, heights, apexes, impacts, hold):
    """s(t) of the drop: held at h0 before the release (if `hold`), then the flights."""
    k = np.searchsorted(impacts, t)  # flight k: after impact k - 1, before impact k
    k = np.minimum(k, len(heights) - 1)
    s = heights[k] - 0.5 * G * (t - apexes[k]) ** 2
    if hold:
        s = np.where(t < apexes[0], heights[0], s)
    return np.maximum(s, 0.0)


def _record(rng, fps, Vt, noise, start, dropped=0.0, outliers=0):
    """A SYNTHETIC record and its truth: (t, s, params, heights, apexes, impacts)."""
    params = im.Params(Vt=Vt, eta_air=0.0)
    e = rng.uniform(0.75, 0.9)
    h0 = rng.uniform(0.01, 0.03)
    phase = rng.uniform(0.0, 1.0) / fps  # the camera's phase: t0 uniform over one frame
    t_release = 0.0
    heights, apexes, impacts = _bounces(h0, e, t_release, 0.6)
    first = {"rest": -0.02, "mid-fall": 0.3 * math.sqrt(2 * h0 / G), "mid-flight": None}[start]
    if first is None:  # on the rise after the first impact
        first = impacts[0] + 0.3 * (apexes[1] - impacts[0])
    t = first + phase + np.arange(int((0.6 - first) * fps)) / fps
    if dropped:
        t = np.sort(rng.choice(t, size=int(len(t) * (1 - dropped)), replace=False))
    s = _gap(t, heights, apexes, impacts, hold=True) + noise * rng.standard_normal(len(t))
    flying = np.flatnonzero(s > 3e-3)
    for i in rng.choice(flying, size=outliers, replace=False):
        s[i] = 0.0 if rng.uniform() < 0.5 else s[i] + 40 * noise * rng.choice([-1, 1])
    return t, s, params, heights, apexes, impacts


def _truth_of(fit, t, heights, apexes, impacts):
    """The true flight a fitted one lies in (its frames between the same two impacts)."""
    middle = t[(fit.start + fit.stop - 1) // 2]
    return int(np.searchsorted(impacts, middle))


def _expected(t, s_true, params, noise, impacts, heights):
    """The true flights with at least 5 frames clear of the bridge range (a margin of 3
    noise sigma and 5 more for safety): every one must be found."""
    clear = s_true > float(params.s_c) + 8 * noise
    k = np.minimum(np.searchsorted(impacts, t), len(heights) - 1)
    return {int(j) for j in np.unique(k[clear]) if np.sum(clear & (k == j)) >= 5}


def _check(records):
    """Every flight found, none twice, none made up; the apex energies' coverage and bias."""
    z, rel = [], []
    for t, s, params, heights, apexes, impacts, noise in records:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # skipped short flights, rejected outliers
            fits = im.fit_flights(t, s, params)
        s_true = _gap(t, heights, apexes, impacts, hold=True)
        found = [_truth_of(f, t, heights, apexes, impacts) for f in fits]
        assert len(found) == len(set(found)), "a flight was fitted twice (a false cut)"
        assert _expected(t, s_true, params, noise, impacts, heights) <= set(found)
        m = float(params.m)
        for f, j in zip(fits, found):
            E_true = m * G * heights[j]
            z.append((f.E - E_true) / f.sigma_E)
            rel.append(f.E / E_true - 1)
    z, n = np.asarray(z), len(z)
    inside = np.mean(np.abs(z) < 1)
    sd = math.sqrt(COVERED * (1 - COVERED) / n)
    assert abs(inside - COVERED) < 3 * sd, (inside, n)
    assert abs(np.mean(rel)) < 0.005
    return n


def test_no_frame_near_the_plate_does_not_merge_flights():
    """The case that merged flights: 491.3 frames/s, a small bridge (Vt = 0.04), the camera's
    phase at random, so that at some impacts no frame falls below s_c + margin."""
    rng = np.random.default_rng(1)
    records, merged = [], 0
    for _ in range(30):
        noise = 5e-6
        t, s, params, heights, apexes, impacts = _record(rng, 491.3, 0.04, noise, "rest")
        runs = np.diff((s > float(params.s_c) + 3 * noise).astype(int))
        merged += int(np.sum(runs == 1) < len(impacts))  # fewer runs than flights
        records.append((t, s, params, heights, apexes, impacts, noise))
    assert merged > 5  # the draw does hold records where thresholds alone merge flights
    assert _check(records) > 200


@pytest.mark.parametrize("start", ["rest", "mid-fall", "mid-flight"])
def test_records_from_real_cameras(start):
    """Frame rates 250-2000 /s, bridges 0-0.3, 5-20 um of noise, 5 % of the frames dropped,
    two single-frame outliers (a lost track at 0, or 40 sigma off) per record."""
    rng = np.random.default_rng({"rest": 2, "mid-fall": 3, "mid-flight": 4}[start])
    records = []
    for _ in range(24):
        fps = math.exp(rng.uniform(math.log(250), math.log(2000)))
        Vt = 0.0 if rng.uniform() < 0.2 else rng.uniform(0.01, 0.3)
        noise = rng.uniform(5e-6, 20e-6)
        record = _record(rng, fps, Vt, noise, start, dropped=0.05, outliers=2)
        records.append((*record, noise))
    assert _check(records) > 100


def test_outliers_are_reported():
    rng = np.random.default_rng(5)
    t, s, params, heights, apexes, impacts = _record(rng, 1000.0, 0.1, 1e-5, "rest")
    flying = np.flatnonzero(s > 5e-3)
    spoilt = sorted(int(i) for i in flying[[10, len(flying) // 2]])
    s[spoilt[0]] = 0.0  # a lost track
    s[spoilt[1]] += 5e-4  # 50 sigma
    with pytest.warns(UserWarning, match="rejected as outliers"):
        fits = im.fit_flights(t, s, params)
    reported = sorted(i for f in fits for i in f.outliers)
    assert set(spoilt) <= set(reported) and len(reported) <= len(spoilt) + 2
    # without them, the same flights (none cut at the lost track)
    clean = im.fit_flights(np.delete(t, spoilt), np.delete(s, spoilt), params)
    assert len(fits) == len(clean)
