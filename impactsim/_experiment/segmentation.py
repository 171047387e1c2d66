"""Cutting a tracked record into free flights, without needing a frame near the plate.

The frames above the bridge range (s > s_c + margin) form runs; a run is one flight only if
some frame fell in the bridge range at each impact. Whether one does depends on the camera's
phase: at 491 frames/s (2 ms apart) a bead spends ~1.3 ms below a small bridge's s_c, and
when no frame lands there the fall before an impact and the rise after it form one run.
So each run is checked for impacts inside it, and neighbouring runs for a lost track
between them:

- **an impact inside a run** is a kink: the run's lowest frame lies inside it (one flight
  is concave, its lowest frame at an end), one flight fits the run worse than two cut next
  to that frame by more than `SPLIT_CHI2` noise variances, and the two flights meet the
  bridge range within a frame interval of the cut (the parabolas on either side both reach
  the plate there). The cut repeats in each piece (two impacts without a frame between);
- **a lost track** (a frame or two below the threshold in mid-flight, e.g. a tracker that
  returned 0): runs separated by at most `MAX_GAP` frames that one flight fits as well as
  two (within `SPLIT_CHI2` noise variances) are one flight, the frames between outliers;
- **outliers inside a flight** (a single frame off by many sigma) are rejected from its fit
  beyond `OUTLIER_SIGMAS` of the robust noise, and reported.

The noise used here is the robust third-difference estimate (`tracking.noise_estimate`),
which a merged run or an outlier cannot inflate (a median).
"""

from __future__ import annotations

import math

import numpy as np

SPLIT_CHI2 = 25.0  # a cut or a join changes the residual sum of squares by 5 sigma
WINDOW = 8  # frames on either side of a cut that judge it
MAX_GAP = 2  # frames: a shorter dip below the threshold between two runs may be a lost track
OUTLIER_SIGMAS = 5.0  # frames further than this from their flight's fit are rejected
# [m]: the least noise assumed (a noise-free synthetic record), far below a camera's 5-20 um
# and above the flight model's own error (the linearised Schiller-Naumann drag)
NOISE_FLOOR = 1e-7
_MAD_TO_SIGMA = 1.482602218505602  # 1 / Phi^-1(3/4): MAD -> sigma for a Gaussian


def runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """The maximal runs [start, stop) of True in a 1-D boolean array."""
    padded = np.concatenate([[False], mask, [False]])
    edges = np.flatnonzero(np.diff(padded.astype(np.int8)))
    return [(int(a), int(b)) for a, b in zip(edges[::2], edges[1::2])]


class Segmenter:
    """The flights of one record: `fit(frames)` is `(rss, crossings, residuals)` of one
    flight fitted to the frame indices `frames` (>= 3): its residual sum of squares, the
    times at which it rises and falls through the threshold (nan if its apex is below), and
    its residuals."""

    def __init__(self, t, s, threshold, noise, fit):
        self.t, self.s, self.threshold = t, s, threshold
        self.variance = max(noise, NOISE_FLOOR) ** 2
        self.fit = fit

    def _rss(self, frames) -> float:
        return self.fit(frames)[0] if len(frames) >= 3 else 0.0

    def flights(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """`(frames, outliers)` per flight, in time order: frame indices fitted and those
        rejected (a lost track between joined runs, or single frames far off the fit)."""
        # cut first (a run that holds two flights would hide a lost track next to it),
        # then the outliers out of each piece (one would spoil the test of a join)
        cut = [
            self._reject(part)
            for a, b in runs(self.s > self.threshold)
            for part in self._split(np.arange(a, b))
        ]
        out = []
        for frames, lost in self._join(cut):
            kept, rejected = self._reject(frames)
            out.append((kept, np.sort(np.concatenate([rejected, lost]))))
        return out

    def _join(self, pieces):
        joined = [pieces[0]] if pieces else []
        for frames, lost in pieces[1:]:
            prev, prev_lost = joined[-1]
            gap = np.setdiff1d(
                np.arange(prev[-1] + 1, frames[0]), np.concatenate([prev_lost, lost])
            )
            union = np.concatenate([prev, frames])
            one_flight = (
                len(gap) <= MAX_GAP
                and len(prev) >= 3
                and len(frames) >= 3
                and self._rss(union) - self._rss(prev) - self._rss(frames)
                <= SPLIT_CHI2 * self.variance
            )
            if one_flight:
                joined[-1] = (union, np.concatenate([prev_lost, gap, lost]))
            else:
                joined.append((frames, lost))
        return joined

    def _side(self, frames, toward_end: bool) -> np.ndarray:
        """The frames next to a cut that one flight fits: from 3 (or what there is) up to
        WINDOW, grown while the fit stays within the noise (so that the window does not
        reach over the flight's other end into the next impact)."""
        n = len(frames)
        take = (lambda w: frames[n - w :]) if toward_end else (lambda w: frames[:w])
        best = take(min(3, n))
        for w in range(4, min(WINDOW, n) + 1):
            piece = take(w)
            if self._rss(piece) > (w - 2 + 5.0 * math.sqrt(2.0 * (w - 2))) * self.variance:
                break
            best = piece
        return best

    def _split(self, frames) -> list[np.ndarray]:
        """Cut a run at the impacts inside it: its lowest frame first, judged on the frames
        next to it (the run's other parts may hold more impacts), then each piece again."""
        n = len(frames)
        if n < 4:
            return [frames]
        s = self.s[frames]
        # candidates: the interior local minima, lowest first (a run's lowest frame may be
        # at its end, next to the impact that ended it)
        minima = np.flatnonzero((s[1:-1] <= s[:-2]) & (s[1:-1] <= s[2:])) + 1
        for lowest in minima[np.argsort(s[minima])]:
            best = None
            for cut in (lowest, lowest + 1):
                left, right = self._side(frames[:cut], True), self._side(frames[cut:], False)
                union = np.concatenate([left, right])
                gain = self._rss(union) - self._rss(left) - self._rss(right)
                if (best is None or gain > best[0]) and self._meet(left, right):
                    best = (gain, cut)
            if best is not None and best[0] > SPLIT_CHI2 * self.variance:
                return self._split(frames[: best[1]]) + self._split(frames[best[1] :])
        return [frames]

    def _meet(self, left, right) -> bool:
        """Do the flights on either side of a cut reach the threshold within a frame
        interval of it (the fall's descent and the rise's ascent), as at an impact?"""
        t_before, t_after = self.t[left[-1]], self.t[right[0]]
        slack = t_after - t_before
        window = (t_before - slack, t_after + slack)
        for piece, which in ((left, 1), (right, 0)):
            if len(piece) < 3:
                continue  # too short to fit: its end frame is next to the cut anyway
            crossing = self.fit(piece)[1][which]
            if not (math.isfinite(crossing) and window[0] <= crossing <= window[1]):
                return False
        return True

    def _reject(self, frames) -> tuple[np.ndarray, np.ndarray]:
        """Frames beyond OUTLIER_SIGMAS of the noise from the flight's fit, rejected one at
        a time (the worst first, then refitted). The noise is the record's robust estimate,
        or the flight's own robust scatter where that is larger (a model that does not fit
        exactly, e.g. a noise-free record fitted with the wrong drag: no frame is an outlier
        of a systematic misfit)."""
        rejected = []
        while len(frames) > 3:
            residuals = self.fit(frames)[2]
            scatter = _MAD_TO_SIGMA * float(np.median(np.abs(residuals)))
            limit = OUTLIER_SIGMAS**2 * max(self.variance, scatter**2)
            worst = int(np.argmax(residuals**2))
            if residuals[worst] ** 2 <= limit:
                break
            rejected.append(frames[worst])
            frames = np.delete(frames, worst)
        return frames, np.asarray(rejected, int)
