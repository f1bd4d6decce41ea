"""Which recording and time span a scenario window covers; the leakage guard and the splits.

A learned predictor is only judged fairly on windows it has not seen. Two windows **overlap**
when

- they come from the same recording (a log or a scenario file: the part of
  :attr:`~compare.scenario.Scenario.scenario_id` before ``"@"``, which the real-data loaders write
  as ``"<log or scenario id>@<frame of t = 0>"``) and their time spans intersect: a window with
  t = 0 at frame f and a history of N states and F future points spans the frames
  ``[f − N + 1, f + F]``. An id without an ``"@<integer>"`` suffix (the synthetic suite, files a
  user wrote) has no known span: the window is taken to cover its whole recording, so any two
  windows with that id overlap;
- or they have the same :attr:`~compare.scenario.Scenario.key`;
- or their histories are the same positions (to the millimetre): a copy under another name.

Windows of other actors of the same recording at the same time count as overlapping too: the
evaluation actor's future is visible in the training windows of its neighbours' scene.

:func:`check_no_leakage` refuses an evaluation set with any window overlapping a training one;
:func:`split_scenarios` splits a set so that the guard passes, by recording (``"file"``), by
scene (``"scene"``: the chains of mutually overlapping windows of one recording) or by time
(``"time"``: the end of every recording is held out, and windows that straddle the cut are
dropped).

Examples
--------
>>> from compare.synthetic import synthetic_suite
>>> train, test = split_scenarios(synthetic_suite(count_per_kind=2), by="scene", seed=0)
>>> len(train), len(test)
(10, 4)
>>> check_no_leakage(TrainingWindows.from_scenarios(train), test)
>>> check_no_leakage(TrainingWindows.from_scenarios(train), train[:1])
Traceback (most recent call last):
...
us_core.errors.InputError: scenarios: 1 of 1 evaluation windows overlap the training windows ...
"""

from __future__ import annotations

import hashlib
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from compare.scenario import Scenario
from us_core.errors import InputError
from us_core.validation import check_integer, check_number

__all__ = ["TrainingWindows", "check_no_leakage", "split_scenarios", "window_span"]

SplitBy = Literal["file", "scene", "time"]
_FRAME = re.compile(r"^(?P<log>.*)@(?P<frame>-?\d+)$")
# Marks an unknown span (the whole recording).
_UNKNOWN = np.iinfo(np.int64).min


def window_span(scenario: Scenario) -> tuple[str, int | None, int | None]:
    """The recording of a window and its span of frames (None, None when unknown).

    Parameters
    ----------
    scenario : Scenario

    Returns
    -------
    recording : str
        The part of the scenario id before ``"@<frame>"`` (the whole id when it has none).
    first, last : int or None
        The frames of the oldest history state and of the last future point.

    Examples
    --------
    >>> import numpy as np
    >>> from compare.scenario import ActorHistory, LaneGraph
    >>> h = ActorHistory(np.zeros((21, 2)), *np.zeros((4, 21)))
    >>> s = Scenario("log7@49", "a", "av2", h, np.zeros((60, 2)), LaneGraph({}), [])
    >>> window_span(s)
    ('log7', 29, 109)
    """
    m = _FRAME.match(scenario.scenario_id)
    if m is None:
        return scenario.scenario_id, None, None
    frame = int(m.group("frame"))
    first = frame - (len(scenario.history.xy) - 1)
    return m.group("log"), first, frame + len(scenario.future)


def _fingerprint(scenario: Scenario) -> str:
    xy = np.round(np.asarray(scenario.history.xy, dtype=np.float64), 3) + 0.0  # no -0.0
    return hashlib.blake2b(xy.tobytes(), digest_size=8).hexdigest()


@dataclass(frozen=True, eq=False)
class TrainingWindows:
    """The identities of the windows a predictor was fitted on (for the leakage guard).

    Attributes
    ----------
    recordings : ndarray of str, shape (N,)
        The recording of each window (:func:`window_span`).
    first, last : ndarray of int64, shape (N,)
        Its span of frames; the smallest int64 where unknown (the whole recording).
    keys : ndarray of str, shape (N,)
        ``scenario.key``.
    fingerprints : ndarray of str, shape (N,)
        A hash of the history's positions rounded to 1 mm.
    """

    recordings: NDArray[np.str_]
    first: NDArray[np.int64]
    last: NDArray[np.int64]
    keys: NDArray[np.str_]
    fingerprints: NDArray[np.str_]

    @classmethod
    def from_scenarios(cls, scenarios: Sequence[Scenario]) -> TrainingWindows:
        """The identities of ``scenarios``."""
        spans = [window_span(s) for s in scenarios]
        return cls(
            recordings=np.array([r for r, _, _ in spans], dtype=str),
            first=np.array([_UNKNOWN if a is None else a for _, a, _ in spans], dtype=np.int64),
            last=np.array([_UNKNOWN if b is None else b for _, _, b in spans], dtype=np.int64),
            keys=np.array([s.key for s in scenarios], dtype=str),
            fingerprints=np.array([_fingerprint(s) for s in scenarios], dtype=str),
        )

    def __len__(self) -> int:
        return int(self.keys.shape[0])

    def to_arrays(self, prefix: str = "windows_") -> dict[str, NDArray[np.generic]]:
        """The arrays to store in a model file, under ``prefix + name``."""
        return {
            prefix + "recordings": self.recordings,
            prefix + "first": self.first,
            prefix + "last": self.last,
            prefix + "keys": self.keys,
            prefix + "fingerprints": self.fingerprints,
        }

    @classmethod
    def from_arrays(
        cls, arrays: Mapping[str, NDArray[np.generic]], prefix: str = "windows_"
    ) -> TrainingWindows:
        """Rebuild from :meth:`to_arrays`."""
        try:
            return cls(
                recordings=np.asarray(arrays[prefix + "recordings"]).astype(str),
                first=np.asarray(arrays[prefix + "first"], dtype=np.int64),
                last=np.asarray(arrays[prefix + "last"], dtype=np.int64),
                keys=np.asarray(arrays[prefix + "keys"]).astype(str),
                fingerprints=np.asarray(arrays[prefix + "fingerprints"]).astype(str),
            )
        except KeyError as e:
            raise InputError("path", f"the model file has no {e.args[0]!r} array") from None

    def summary(self) -> str:
        """One line: how many windows from how many recordings."""
        return f"{len(self)} windows from {len(set(self.recordings.tolist()))} recordings"


def _overlaps(train: TrainingWindows, scenario: Scenario) -> str | None:
    """Why ``scenario`` overlaps a training window (None when it does not)."""
    key = scenario.key
    hit = np.flatnonzero(train.keys == key)
    if hit.size:
        return f"{key!r} is a training window"
    recording, first, last = window_span(scenario)
    same = np.flatnonzero(train.recordings == recording)
    if same.size:
        a, b = train.first[same], train.last[same]
        if first is None or last is None:
            j = int(same[0])
            return (
                f"{key!r} has no known span and shares recording {recording!r} with "
                f"{str(train.keys[j])!r}"
            )
        unknown = a == _UNKNOWN
        inter = unknown | ((a <= last) & (b >= first))
        if inter.any():
            j = int(same[np.flatnonzero(inter)[0]])
            return (
                f"{key!r} (frames {first}..{last} of {recording!r}) overlaps training window "
                f"{str(train.keys[j])!r}"
            )
    hit = np.flatnonzero(train.fingerprints == _fingerprint(scenario))
    if hit.size:
        return f"{key!r} has the same history as training window {str(train.keys[int(hit[0])])!r}"
    return None


def check_no_leakage(train: TrainingWindows, scenarios: Sequence[Scenario]) -> None:
    """Refuse evaluation windows that overlap the training windows (rules in the module docstring).

    Parameters
    ----------
    train : TrainingWindows
        What the predictor was fitted on (``predictor.training``).
    scenarios : sequence of Scenario
        The evaluation windows.

    Raises
    ------
    InputError
        Naming ``scenarios``: how many overlap and the first one, with the reason.
    """
    if not isinstance(train, TrainingWindows):
        raise InputError("train", f"must be TrainingWindows, got {type(train).__name__}")
    reasons = [r for r in (_overlaps(train, s) for s in scenarios) if r is not None]
    if reasons:
        raise InputError(
            "scenarios",
            f"{len(reasons)} of {len(scenarios)} evaluation windows overlap the training windows "
            f"of the predictor (first: {reasons[0]}); evaluate on other recordings or times "
            "(compare.predictors.split_scenarios)",
        )


def _scenes(spans: Sequence[tuple[str, int | None, int | None]]) -> list[str]:
    """Scene label per window: the chains of overlapping windows of one recording."""
    by_recording: dict[str, list[int]] = {}
    for i, (rec, _, _) in enumerate(spans):
        by_recording.setdefault(rec, []).append(i)
    labels = [""] * len(spans)
    for rec, members in by_recording.items():
        timed = sorted(
            (
                (a, b, i)
                for i in members
                for a, b in [spans[i][1:]]
                if a is not None and b is not None
            )
        )
        if len(timed) < len(members):  # an unknown span covers the whole recording
            for i in members:
                labels[i] = rec
            continue
        chain, end = 0, timed[0][1]
        for a, b, i in timed:
            if a > end:
                chain += 1
            end = max(end, b)
            labels[i] = f"{rec}#{chain}"
    return labels


def split_scenarios(
    scenarios: Sequence[Scenario],
    *,
    by: SplitBy = "file",
    eval_fraction: float = 0.25,
    seed: int = 0,
) -> tuple[list[Scenario], list[Scenario]]:
    """Split windows into training and evaluation sets that :func:`check_no_leakage` accepts.

    Parameters
    ----------
    scenarios : sequence of Scenario
    by : {"file", "scene", "time"}
        ``"file"``: whole recordings go to one side; ``"scene"``: whole chains of overlapping
        windows of one recording (every synthetic scene is one); ``"time"``: every recording with
        known spans is cut in time, its last ``eval_fraction`` of frames held out, and the windows
        that straddle the cut are dropped (recordings without spans go whole, as for "file").
    eval_fraction : float
        Share in (0, 1) of the groups (or of each recording's frames) held out.
    seed : int
        Seeds the shuffle of the groups (``numpy.random.default_rng``); the same seed and
        windows give the same split.

    Returns
    -------
    train, evaluation : list of Scenario
        In their input order.

    Raises
    ------
    InputError
        Unknown ``by``, a fraction out of range, or a split with an empty side (too few
        recordings or scenes).
    """
    fraction = check_number("eval_fraction", eval_fraction, low=0.0, high=1.0, strict=True)
    if fraction >= 1.0:
        raise InputError("eval_fraction", f"must be < 1, got {eval_fraction!r}")
    seed = check_integer("seed", seed, low=0)
    if by not in ("file", "scene", "time"):
        raise InputError("by", f"unknown {by!r}; valid: 'file', 'scene', 'time'")
    n = len(scenarios)
    if n < 2:
        raise InputError("scenarios", f"need at least 2 windows to split, got {n}")
    spans = [window_span(s) for s in scenarios]
    groups = _scenes(spans) if by == "scene" else [rec for rec, _, _ in spans]
    side = np.zeros(n, dtype=np.int8)  # 0 train, 1 evaluation, -1 dropped
    whole = sorted(set(groups))
    if by == "time":
        members: dict[str, list[int]] = {}
        for i, g in enumerate(groups):
            members.setdefault(g, []).append(i)
        whole = []
        for g, idx in sorted(members.items()):
            firsts = [spans[i][1] for i in idx]
            lasts = [spans[i][2] for i in idx]
            if any(a is None for a in firsts) or any(b is None for b in lasts):
                whole.append(g)
                continue
            a = np.array(firsts, dtype=float)
            b = np.array(lasts, dtype=float)
            cut = b.max() - fraction * (b.max() - a.min())
            side[idx] = np.where(a > cut, 1, np.where(b <= cut, 0, -1))
    if whole:
        order = np.random.default_rng(seed).permutation(len(whole))
        # At least one group to each side when there are two or more.
        count = min(len(whole) - 1, max(1, round(fraction * len(whole))))
        held = {whole[int(j)] for j in order[:count]}
        chosen = set(whole)
        for i, g in enumerate(groups):
            if g in chosen:
                side[i] = 1 if g in held else 0
    train = [s for s, k in zip(scenarios, side, strict=True) if k == 0]
    evaluation = [s for s, k in zip(scenarios, side, strict=True) if k == 1]
    if not train or not evaluation:
        raise InputError(
            "scenarios",
            f"a split by {by!r} of {n} windows leaves {len(train)} for training and "
            f"{len(evaluation)} for evaluation; need more recordings or scenes",
        )
    return train, evaluation
