"""Test-time rotation search: learned descriptors that are not fully rotation invariant
match best when both clouds share an orientation, so the source is described under a few
candidate rotations and the candidate whose matches agree best (inliers of a RANSAC on its
mutual matches) supplies the source features. No ground truth is used.

Why about the camera's y axis: 3DMatch fragments are in the frame of a handheld RGB-D
camera held roughly upright, so gravity is close to the camera's -y axis and the relative
rotation of two fragments is mostly a yaw about y (on the dev-train pairs, the residual
rotation left after the best yaw is 14.5° median, 28° at the 90th percentile;
docs/evaluation.md).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any

import numpy as np

from ._validate import integer
from .model.describe import GRIDS, check_grids  # noqa: F401  (the search's options)
from .ransac import Sc2Result
from .yaw import yaw_gap

if TYPE_CHECKING:
    from .ransac import RansacResult
    from .up import Up
    from .yaw import YawPrior

#: Candidates of ``register`` and ``lahnet evaluate`` (indoors): 30° yaw steps, so some
#: candidate is within 15° of the true yaw, inside what the descriptors tolerate.
DEFAULT_ROTATION_SEARCH = 12


def yaw_rotations(steps: int, axis: int = 1) -> np.ndarray:
    """(steps, 3, 3) rotations by ``2 pi k / steps`` about coordinate ``axis``; the first
    is the identity."""
    steps = integer(steps, "rotation_search", minimum=1, maximum=360)
    return _about(2 * np.pi * np.arange(steps) / steps, axis)


def grid_yaws(steps: int) -> list[float]:
    """The ``steps`` evenly spaced yaws (degrees) from 0."""
    return [360.0 * k / steps for k in range(steps)]


def yaws_about(yaws: Any, axis: int = 1) -> np.ndarray:
    """(len(yaws), 3, 3) rotations by each of ``yaws`` (degrees) about coordinate ``axis``:
    a direction at angle ``phi`` in the plane of the two other coordinates (the first
    towards the second) goes to ``phi + yaw``."""
    return _about(np.radians(np.asarray(yaws, np.float64).reshape(-1)), axis)


def _about(t: np.ndarray, axis: int) -> np.ndarray:
    """Rotations by the angles ``t`` (radians) about coordinate ``axis``."""
    axis = integer(axis, "up_axis", minimum=0, maximum=2)
    out = np.tile(np.eye(3), (len(t), 1, 1))
    i, j = [a for a in range(3) if a != axis]
    c, s = np.cos(t), np.sin(t)
    out[:, i, i], out[:, i, j], out[:, j, i], out[:, j, j] = c, -s, s, c
    return out


#: Re-orientation rounds after the yaw search: the source is described again turned by the
#: kept candidate's estimated rotation, i.e. in the target's orientation as far as that
#: estimate is right (docs/evaluation.md, "Rotation search").
DEFAULT_REORIENT = 1

#: Candidates are first scored on this many sampled voxels per cloud (matching costs the
#: product of the two counts). When the best has at least ``CONFIDENT_INLIERS`` and at least
#: ``CONFIDENT_RATIO`` times the score of every candidate more than one step away, only it
#: (and ``DECIDED_NEIGHBOURS`` neighbours on each side) is scored again on ``num_points``;
#: otherwise all are. On the dev-val pairs this kept the full search's choice on every pair
#: and decided 77 of 104 3DMatch and 16 of 81 3DLoMatch pairs early (docs/evaluation.md).
COARSE_POINTS = 2000
CONFIDENT_INLIERS = 20
CONFIDENT_RATIO = 2.0
#: Neighbours on each side of a clear coarse winner that are scored in full with it. None:
#: the re-orientation turns the winner by its full 3D estimate, which takes out the yaw
#: residual a neighbour would (with 1, as before 2026-12-18: the same dev-val RR at 5000
#: points, two sc2 scores more per decided pair; docs/evaluation.md).
DECIDED_NEIGHBOURS = 0
#: What the full scores and re-orientations count: sc2's inliers among every nearest
#: feature (a steadier count at low overlap than RANSAC's among mutual matches;
#: docs/evaluation.md, "Scoring") or ``"ransac"``.
DEFAULT_SCORER = "sc2"
SCORERS = ("sc2", "ransac")
#: The shortcut (``shortcut=True``): the unturned source is scored first, as a full
#: candidate is with sc2, and kept without the search when at least this share of its
#: nearest-feature matches are inliers of the estimate. Set on the dev-train pairs, where
#: wrong estimates reached 0.26 at most (docs/evaluation.md, "Shortcut").
SHORTCUT_RATIO = 0.4
#: ``register``'s ``sc2_sample``: the shortcut's sc2 runs on this many of its matches and
#: refits that winner on all of them (``lr.sc2(sample=, sample_inliers=0)``). The shortcut
#: only asks whether ``SHORTCUT_RATIO`` of the matches are inliers, and a sample short of
#: ``SAMPLE_SHARE`` inliers never led to a yes: on 1034 shortcut calls its refit reached a
#: share of 0.214 at most (docs/estimation.md, "The shortcut's sample decides").
#: ``lr.sc2``'s own sampled pass stops at ``SAMPLE_SHARE`` (:func:`sampled_pass`): on the
#: unseen-scene proxy wrong winners of a 1000 sample had at most 77 inliers
#: (docs/estimation.md, "A sampled first pass").
REGISTER_SC2_SAMPLE = 1000
SAMPLE_SHARE = 0.2


def sampled_pass(sample: int, final: bool = False) -> dict[str, int]:
    """``lr.sc2``'s keywords for a first pass on ``sample`` matches that stops at
    ``SAMPLE_SHARE`` of them inliers (0: none); ``final``: that always stops (the full
    estimator then runs only on fewer than ``2 * sample`` matches)."""
    share = 0.0 if final else SAMPLE_SHARE
    return {"sample": sample, "sample_inliers": int(np.ceil(share * sample))}


#: The search's yaw candidates (``yaw_candidates``): the grid, the wall prior's four yaws
#: (:mod:`lahnet_rs.yaw`), the grid with the prior's yaws snapped in, or the grid searched
#: in two stages, the grid yaws nearest the prior's first (see ``CONFIDENT_SHARE``).
YAW_CANDIDATES = ("grid", "walls", "snapped", "staged")
#: ``register``'s, ``search``'s and ``lahnet evaluate``'s: on the dev-val pairs and the
#: unseen-scene proxy it registered the same pairs as the grid at every size, and a
#: searched pair whose first stage is confident costs about half (docs/evaluation.md,
#: "Staged yaw candidates").
DEFAULT_YAW_CANDIDATES = "staged"
#: Two grids match better everywhere but registered fewer dev-val pairs through the search
#: (docs/evaluation.md, "Two voxel grids").
DEFAULT_GRIDS = 1
#: A confident estimate: at least this share of its matches are its inliers. Then the staged
#: search does not describe the rest of the grid, and two-sided ``register`` does not search
#: the backward direction (``pipeline.CONFIDENT_FORWARD``). Wrong forward estimates of the
#: grid search reached 0.12 at most on dev-val and 0.066 on the unseen-scene proxy
#: (scripts/confident_forward.py; docs/evaluation.md, "Two-sided registration").
CONFIDENT_SHARE = 0.2
#: The staged search's first-stage winner is re-oriented only when at least this share of
#: its matches are inliers; below it, the rest of the grid is searched at once. The
#: re-orientation raised a first-stage winner's share by 1.8x at most (16 dev-val and 24
#: proxy 3DMatch pairs that needed the search), so half of ``CONFIDENT_SHARE`` would not
#: have become confident.
FIRST_STAGE_FLOOR = 0.1


#: With ``free_space``: the candidates in the running have at least this share of the best
#: candidate's inliers; the one of them with the fewest free-space violations is kept.
FREE_SPACE_SHARE = 0.5
#: With ``free_space_rivals`` (and the sc2 scorer): each scored candidate also brings up to
#: this many of sc2's runner-up hypotheses (distinct from its estimate:
#: ``lr.sc2(alternatives=)``) into the running: a slide along a wall can be sc2's best fit of
#: a right rotation, the right translation a runner-up (docs/evaluation.md, "Rivals").
FREE_SPACE_ALTERNATIVES = 5


def check_options(
    level: Any,
    scorer: Any,
    scorer_name: str = "scorer",
    shortcut: Any = True,
    free_space: Any = False,
    free_space_rivals: Any = False,
    yaw_candidates: Any = DEFAULT_YAW_CANDIDATES,
) -> None:
    """Refuses a flag that is not a bool, an unknown scorer (``scorer_name``: the caller's
    name for it, for the message) or ``yaw_candidates`` and ``free_space_rivals`` without
    ``free_space``."""
    flags = (
        ("level", level),
        ("shortcut", shortcut),
        ("free_space", free_space),
        ("free_space_rivals", free_space_rivals),
    )
    for name, flag in flags:
        if not isinstance(flag, bool):
            raise TypeError(f"{name} must be a bool, got {type(flag).__name__}")
    if scorer not in SCORERS:
        raise ValueError(f"{scorer_name} must be one of {', '.join(SCORERS)}, got {scorer!r}")
    if yaw_candidates not in YAW_CANDIDATES:
        raise ValueError(
            f"yaw_candidates must be one of {', '.join(YAW_CANDIDATES)}, got {yaw_candidates!r}"
        )
    if free_space_rivals and not free_space:
        raise ValueError("free_space_rivals widens the free-space pool: it needs free_space=True")


@dataclass(frozen=True, eq=False)  # compared by identity: fields hold arrays
class Scored:
    """A candidate's score and what it came from: the sampled voxels of the candidate
    (``source_index``) and of the target (``target_index``), their matches
    (``correspondences``, indices into the two samples) and the estimator's result
    (``result``, None without matches), whose transform maps the candidate's turned copy
    onto the target."""

    count: int
    source_index: np.ndarray
    target_index: np.ndarray
    correspondences: np.ndarray
    result: RansacResult | None = None

    @property
    def transform(self) -> np.ndarray:
        return np.eye(4) if self.result is None else self.result.transform


@dataclass
class SearchResult:
    """The chosen candidate: source voxels (in the source's own frame) and features, the
    target's, the index of the rotation, the candidates' scores (0 for those a clear
    coarse winner spared) and every candidate's coarse score, and the rotation the
    kept source features were computed under (``rotation``; the yaw candidate's or a
    re-orientation's) with the re-orientation scores: one list per re-oriented candidate,
    the winner's first, then a far rival's when the coarse stage was undecided; ``ups``:
    the source's and the target's :class:`~lahnet_rs.up.Up` when the clouds were levelled;
    ``scored``: the kept copy's :class:`Scored` (its estimate maps ``rotation`` applied to
    the source onto the target); ``shortcut``: the unturned source agreed well enough that
    no yaw candidate was described (then ``scores`` holds its score alone and
    ``reorient_scores`` its re-orientations'); ``violations``: with ``free_space``, the kept
    estimate's free-space violations (:func:`lahnet_rs.freespace.violations`); ``yaws``:
    each candidate's yaw (degrees; None without a search); ``prior``: the wall prior
    (:mod:`lahnet_rs.yaw`) when asked for, whose yaws are the candidates when usable;
    ``described``: the unturned source's and the target's :class:`Described` (each None
    where not made), for ``search(known=)``."""

    src_points: np.ndarray
    src_features: np.ndarray
    tgt_points: np.ndarray
    tgt_features: np.ndarray
    index: int
    scores: list[int]
    coarse_scores: list[int] | None = None
    rotation: np.ndarray | None = None
    reorient_scores: list[list[int]] | None = None
    ups: tuple[Up, Up] | None = None
    scored: Scored | None = None
    shortcut: bool = False
    violations: int | None = None
    yaws: list[float] | None = None
    prior: YawPrior | None = None
    described: tuple[Described | None, Described | None] | None = None
    early: bool = False


def _features(
    model: Any,
    sources: list[np.ndarray],
    target: np.ndarray,
    voxel_size: float,
    described: tuple[np.ndarray, np.ndarray] | None = None,
    grids: int = 1,
):
    """Voxels and features of every source copy and of the target, in one batch:
    ``(pts, feats, tp, tfs)`` with ``tfs[i]`` the target's features to match copy ``i``
    with. With an Interaction Transformer the target's features depend on its partner, so
    the target is described once beside each copy (its plan built once). Without one,
    every copy shares one description, and ``described`` (the target's voxels and
    features from an earlier call) is used instead of describing it again. ``grids``:
    features averaged over that many voxel grids (:func:`.model.describe.describe_clouds`)."""
    from .model.describe import describe_clouds

    n = len(sources)
    partnered = getattr(model, "it", None) is not None
    reuse = described is not None and not partnered
    clouds = list(sources) if reuse else [*sources, target]
    pairs: list[tuple[int, int]] = []
    if partnered:  # one target per copy: clouds [s_0 .. s_n-1, t x n]
        clouds += [target] * (n - 1)
        pairs = [(i, n + i) for i in range(n)]
    pts, feats = describe_clouds(model, clouds, voxel_size, pairs, grids)
    if reuse:
        tp, tf = described
        return pts, feats, tp, [tf] * n
    tfs = feats[n:] if pairs else [feats[n]] * n
    return pts[:n], feats[:n], pts[n], tfs


def _score(
    pts: np.ndarray,
    feats: np.ndarray,
    tp: np.ndarray,
    tf: np.ndarray,
    ti: np.ndarray,
    num_points: int,
    distance: float,
    seed: list[int],
    scorer: str = "ransac",
    alternatives: int = 0,
    sample: int = 0,
    final: bool = False,
) -> Scored:
    """Inliers of ``num_points`` sampled source voxels matched with the target sample
    ``ti``, and the estimate: ``"ransac"`` on the mutual matches, ``"sc2"`` on every
    nearest feature (with up to ``alternatives`` runner-ups; ``sample``: sc2's first pass on
    that many of the matches, :func:`sampled_pass`, ``final`` or not). Each score draws from
    its own ``seed``, so it does not depend on which others are scored."""
    from .correspond import mutual_matches
    from .ransac import ransac, sc2

    rng = np.random.default_rng(seed)
    si = rng.choice(len(pts), min(num_points, len(pts)), replace=False)
    c = mutual_matches(feats[si], tf[ti], mutual=scorer == "ransac")
    if len(c) < 3:
        return Scored(0, si, ti, c)
    if scorer == "sc2":
        opts = sampled_pass(sample, final)
        est = sc2(pts[si], tp[ti], c, distance=distance, alternatives=alternatives, **opts)
    else:
        seed = int(rng.integers(1 << 31))
        est = ransac(pts[si], tp[ti], c, distance=distance, max_iterations=10_000, seed=seed)
    return Scored(int(est.inliers.sum()), si, ti, c, est)


def _far(n: int, k: int, yaws: list[float] | None = None) -> list[int]:
    """Candidates far from ``k``: more than one step away on the grid of ``n`` yaws, or,
    for candidates at ``yaws`` (degrees, the wall prior's), more than 1.5 steps of the
    default grid (45°) away."""
    if yaws is None:
        return [j for j in range(n) if min(abs(j - k), n - abs(j - k)) > 1]
    limit = 1.5 * 360.0 / DEFAULT_ROTATION_SEARCH
    return [j for j in range(n) if yaw_gap(yaws[j], yaws[k]) > limit]


def _to_score(coarse: list[int], yaws: list[float] | None = None) -> list[int]:
    """Candidates to score in full: the coarse winner (with ``DECIDED_NEIGHBOURS``
    neighbours in the list) when it is clear (see ``CONFIDENT_RATIO``; ``yaws``: see
    :func:`_far`), else every one."""
    n, k = len(coarse), int(np.argmax(coarse))
    far = [coarse[j] for j in _far(n, k, yaws)]
    if far and coarse[k] >= CONFIDENT_INLIERS and coarse[k] >= CONFIDENT_RATIO * max(far):
        return sorted({(k + d) % n for d in range(-DECIDED_NEIGHBOURS, DECIDED_NEIGHBOURS + 1)})
    return list(range(n))


def _in_the_running(coarse: list[int], full: list[int]) -> list[int]:
    """With ``free_space_rivals``: the candidates not yet scored in full whose coarse score reaches
    ``FREE_SPACE_SHARE`` of the best. A clear coarse winner is scored alone, but a rival
    with half its inliers may still be the one that leaves the free space empty."""
    cut = FREE_SPACE_SHARE * max(coarse)
    return [k for k in range(len(coarse)) if k not in full and coarse[k] >= cut]


def _rival(scores: list[int], best: int, yaws: list[float] | None = None) -> int | None:
    """The best-scoring candidate far from ``best`` (:func:`_far`; None without one)."""
    far = [j for j in _far(len(scores), best, yaws) if scores[j] > 0]
    return max(far, key=lambda j: (scores[j], -j)) if far else None


def _prepare(
    source: np.ndarray, target: np.ndarray, voxel_size: float, num_points: int, seed: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The thinned source, the voxelised target and the sample of its voxels every
    candidate is scored on: ``(src, tgt, ti)``."""
    from .geometry import voxel_downsample

    # Every turned copy is voxelised again; a dense scan first loses its duplicates at a
    # quarter voxel (kept points are input points, so the voxels barely change).
    src = voxel_downsample(np.asarray(source, np.float32), voxel_size / 4)
    # voxelised once here: the up estimate and the network see the same voxels (voxelising
    # again keeps every point, in order)
    tgt = voxel_downsample(np.asarray(target, np.float32), voxel_size)
    ti = np.random.default_rng([seed, 7]).choice(len(tgt), min(num_points, len(tgt)), replace=False)
    return src, tgt, ti


@dataclass(frozen=True, eq=False)  # compared by identity: fields hold arrays
class Described:
    """An unturned cloud's voxels and features as a search described them, and its up
    estimate (None when the search did not level): a later search of the same two clouds
    (two-sided ``register``'s backward one) uses them instead of describing again."""

    points: np.ndarray
    features: np.ndarray
    up: Up | None = None


def _matching(cloud: np.ndarray, voxel_size: float, known: Described | None) -> Described | None:
    """``known`` when its voxels are exactly those ``cloud`` voxelises to, else None."""
    from .geometry import voxelize

    if known is None:
        return None
    _, index = voxelize(cloud, voxel_size)
    return known if np.array_equal(cloud[index], known.points) else None


def _shortcut(
    model: Any,
    src: np.ndarray,
    tgt: np.ndarray,
    voxel_size: float,
    ti: np.ndarray,
    num_points: int,
    distance: float,
    seed: int,
    sample: int = 0,
    known: tuple[Described | None, Described | None] = (None, None),
    grids: int = 1,
) -> tuple[_Track, bool, np.ndarray, np.ndarray]:
    """The unturned source scored with sc2: ``(track, agrees, tp, tf)``, ``agrees`` when
    enough of its matches are inliers (``SHORTCUT_RATIO``); ``(tp, tf)`` the target's
    description, to reuse; ``sample``: sc2's sampled first pass (:func:`_score`);
    ``known``: the source's and the target's descriptions where already made (each
    checked by :func:`_matching`)."""
    ks, kt = known
    if ks is not None and kt is not None:
        pts, feats, tp, tfs = [ks.points], [ks.features], kt.points, [kt.features]
    else:
        told = None if kt is None else (kt.points, kt.features)
        pts, feats, tp, tfs = _features(model, [src], tgt, voxel_size, told, grids)
    s = _score(
        pts[0],
        feats[0],
        tp,
        tfs[0],
        ti,
        num_points,
        distance,
        [seed, 11],
        "sc2",
        sample=sample,
        final=True,
    )
    agrees = s.count >= CONFIDENT_INLIERS and s.count >= SHORTCUT_RATIO * len(s.correspondences)
    return _Track(0, np.eye(3), s, pts[0], feats[0], tfs[0]), agrees, tp, tfs[0]


@dataclass(eq=False)  # compared by identity: fields hold arrays
class _Track:
    """A candidate being re-oriented: the yaw candidate it started from, its rotation,
    score (with its estimate), voxels, features, the target features it was scored
    against, the re-orientation scores so far."""

    start: int
    rot: np.ndarray
    scored: Scored
    sp: np.ndarray
    sf: np.ndarray
    tf: np.ndarray
    history: list[int] = field(default_factory=list)
    live: bool = True


@dataclass(frozen=True, eq=False)
class _Again:
    """What re-describing and re-scoring a turned source needs: the model, the thinned
    source, the voxelised target with its description ``(tp, tf)``, the target sample
    ``ti`` and the scoring settings (``sample``: sc2's stopping first pass for the staged
    search's first stage, 0: none)."""

    model: Any
    src: np.ndarray
    tgt: np.ndarray
    voxel_size: float
    tp: np.ndarray | None  # None until the first copies are described
    tf: np.ndarray | None
    ti: np.ndarray
    num_points: int
    distance: float
    seed: int
    scorer: str
    alternatives: int = 0
    sample: int = 0
    grids: int = 1
    # Re-oriented copies by turn, and their full scores by (round, start, turn): a fallback's
    # grid stage that turns its winner as the first stage did reuses them.
    made: dict[bytes, tuple[np.ndarray, np.ndarray, np.ndarray]] = field(default_factory=dict)
    scored: dict[tuple[int, int, bytes], Scored] = field(default_factory=dict)

    def reorient(self, tracks: list[_Track], rounds: int, sample: int = 0) -> _Track:
        """``rounds`` of re-orientation (see :func:`search`); the best-scoring track
        (``sample``: the scores' sc2 first pass, :func:`_score`)."""
        for r in range(rounds):
            live = [t for t in tracks if t.live and t.scored.count >= 3]  # < 3: no turn
            if not live:
                break
            turns = [t.scored.transform[:3, :3] @ t.rot for t in live]  # source -> target
            self._describe(turns)
            for t, u in zip(live, turns, strict=True):
                sp, sf, tf = self.made[u.tobytes()]
                s2 = self._score(r, t.start, u, sample)
                t.history.append(s2.count)
                if s2.count > t.scored.count:
                    t.rot, t.scored, t.sp, t.sf, t.tf = u, s2, sp, sf, tf
                else:
                    t.live = False
        return max(tracks, key=lambda t: t.scored.count)  # ties: the first (the winner's)

    def _describe(self, turns: list[np.ndarray]) -> None:
        """The copies of the source turned by ``turns`` not made yet, in one batch (a copy's
        features do not depend on its batch)."""
        new = list({u.tobytes(): u for u in turns if u.tobytes() not in self.made}.values())
        if not new:
            return
        copies = [(self.src @ u.T).astype(np.float32) for u in new]
        p2, f2, _, tfs2 = _features(
            self.model, copies, self.tgt, self.voxel_size, (self.tp, self.tf), self.grids
        )
        for i, u in enumerate(new):
            self.made[u.tobytes()] = (p2[i], f2[i], tfs2[i])

    def _score(self, r: int, start: int, turn: np.ndarray, sample: int) -> Scored:
        """Round ``r``'s score of the copy turned by ``turn`` of the track from ``start``
        (its own seed); a full score made before is reused where a full one is asked for."""
        key = (r, start, turn.tobytes())
        if not _reusable(self.scored.get(key), sample):
            sp, sf, tf = self.made[turn.tobytes()]
            self.scored[key] = self.full_score(sp, sf, tf, [self.seed, 10, r, start], sample)
        return self.scored[key]

    def full_score(
        self, sp: np.ndarray, sf: np.ndarray, tf: np.ndarray, seed: list[int], sample: int
    ) -> Scored:
        """A copy's full score with the search's settings (:func:`_score`)."""
        return _score(
            sp,
            sf,
            self.tp,
            tf,
            self.ti,
            self.num_points,
            self.distance,
            seed,
            self.scorer,
            self.alternatives,
            sample,
        )


def search(
    model: Any,
    source: np.ndarray,
    target: np.ndarray,
    *,
    voxel_size: float,
    steps: int = 12,
    num_points: int = 5000,
    distance: float | None = None,
    seed: int = 0,
    axis: int = 1,
    device: Any = None,
    reorient: int = DEFAULT_REORIENT,
    level: bool = True,
    scorer: str = DEFAULT_SCORER,
    shortcut: bool = True,
    free_space: bool = False,
    free_space_rivals: bool = False,
    sc2_sample: int = 0,
    yaw_candidates: str = DEFAULT_YAW_CANDIDATES,
    known: tuple[Described | None, Described | None] | None = None,
    grids: int = 1,
) -> SearchResult:
    """Describes ``source`` under ``steps`` yaw rotations (:func:`yaw_rotations`) and keeps
    the candidate with the most RANSAC inliers among the mutual matches of ``num_points``
    sampled voxels per cloud (``distance``: 2 voxels). ``steps=1`` is plain extraction;
    ``axis`` is the up axis of the clouds' frames (1: y, a camera's; 2: z, a LiDAR's).

    Then ``reorient`` rounds: the source is described once more turned by the kept
    candidate's estimated rotation (full 3D, so the tilt the yaw grid cannot express is
    taken out too) and that copy replaces the kept one when it scores higher. When the
    coarse stage was undecided, the best candidate more than one step from the winner is
    re-oriented too and the highest-scoring copy of either is kept: a right orientation
    gains many inliers by it, a wrong one does not.

    With ``level`` the yaws are about each cloud's estimated up direction
    (:func:`lahnet_rs.up.estimate_up`) instead of the fixed axis: candidate ``k`` turns
    the source by ``L_t^T Y_k L_s``, where ``L`` levels a cloud's up onto the axis, so a
    camera pitched differently in the two clouds costs no candidate its accuracy.

    The coarse stage scores with RANSAC on mutual matches (what its thresholds were set
    on); the full scores and the re-orientations with ``scorer``: ``"sc2"`` on every
    nearest feature (the default) or ``"ransac"`` on the mutual ones.

    With ``shortcut`` (and the sc2 scorer) the unturned source is described and scored
    first; when at least ``SHORTCUT_RATIO`` of its matches are inliers (and at least
    ``CONFIDENT_INLIERS``), it takes the place of the yaw search's winner: no yaw candidate
    is described, nor is it re-oriented (that round cost half of ``register``'s time for
    the same dev-val recall; docs/evaluation.md, "Shortcut"). Otherwise the search runs,
    reusing that description of the target. ``sc2_sample`` > 0 runs that score's sc2 on so
    many of its matches and refits its winner on all of them (``REGISTER_SC2_SAMPLE``):
    a fraction of the full estimator's cost, and the same yes or no. It also gives the
    staged search's first-stage scores sc2's stopping first pass (:func:`sampled_pass`);
    a fallback scores those candidates again in full.

    With ``free_space`` the kept candidate is the one, among those with at least
    ``FREE_SPACE_SHARE`` of the most inliers, that puts the fewest points in the space the
    other sensor saw empty (:mod:`lahnet_rs.freespace`). ``free_space_rivals`` widens that
    pool: a decided coarse stage also scores in full the candidates with at least
    ``FREE_SPACE_SHARE`` of its best coarse score, and every sc2 score brings up to
    ``FREE_SPACE_ALTERNATIVES`` distinct runner-up hypotheses.

    ``yaw_candidates``: ``"grid"``, the ``steps`` grid; ``"walls"``, the wall prior's four
    yaws (:mod:`lahnet_rs.yaw`, from the clouds' levelled wall normals) when it is usable;
    ``"snapped"``, the grid with the prior's yaws in place of the grid yaws nearest them
    (:func:`_candidates`); ``"staged"`` (the default), the grid in two stages: first the
    grid yaws nearest the prior's, of which only the coarse winner is scored in full and
    re-oriented (not when fewer than ``FIRST_STAGE_FLOOR`` of its matches are inliers);
    when that estimate is :func:`confident` it is kept (``SearchResult.early``)
    and the rest of the grid is never described, otherwise the grid search runs, reusing
    every description and score (re-orientations included), to the same result as
    ``"grid"``. ``SearchResult.yaws`` says which were searched.

    ``known``: the unturned source's and target's :class:`Described` from an earlier search
    of the same clouds (``SearchResult.described``, in that search's roles), used where
    their voxels are exactly these clouds' (not with an Interaction Transformer, whose
    features depend on the partner) instead of describing and levelling again: the same
    result, less work (made with the same ``grids``).

    ``grids``: every description averages its features over that many voxel grids (1 or
    2; :func:`lahnet_rs.model.describe.describe_clouds`)."""
    from .model.describe import extract_features, to_device
    from .up import leveling

    model = to_device(model, device)
    check_options(level, scorer, "scorer", shortcut, free_space, free_space_rivals, yaw_candidates)
    rots = yaw_rotations(steps, axis)
    if len(rots) == 1:  # nothing to choose: the plain pipeline
        sp, sf, tp, tf = extract_features(model, source, target, voxel_size=voxel_size, grids=grids)
        return SearchResult(sp, sf, tp, tf, 0, [0])
    src, tgt, ti = _prepare(source, target, voxel_size, num_points, seed)
    d = 2 * voxel_size if distance is None else float(distance)
    rounds = integer(reorient, "reorient", minimum=0, maximum=10)
    partnered = getattr(model, "it", None) is not None  # features depend on the partner
    ks, kt = (None, None) if known is None or partnered else known
    ks, kt = _matching(src, voxel_size, ks), _matching(tgt, voxel_size, kt)
    described = None if kt is None else (kt.points, kt.features)
    desc_s = None
    sample = integer(sc2_sample, "sc2_sample", minimum=0, maximum=40_000)
    if shortcut and scorer == "sc2":
        track, agrees, tp, tf = _shortcut(
            model, src, tgt, voxel_size, ti, num_points, d, seed, sample, (ks, kt), grids
        )
        if agrees:  # kept as it is: re-orienting it halves register's speed for +1 IR point
            return _result(track, [track], tp, [track.scored.count], shortcut=True)
        described = (tp, tf)
        desc_s = (track.sp, track.sf)
    ups, ls, lt, both = None, np.eye(3), np.eye(3), (None, None)
    if level or yaw_candidates != "grid":
        both = (_up(src, voxel_size, axis, ks), _up(tgt, voxel_size, axis, kt))
        if level:
            ups = both
            ls, lt = (leveling(u.direction, axis) for u in ups)
    pr = None if yaw_candidates == "grid" else wall_prior(both, ls, lt, axis)
    yaws, prior_yaws = _candidates(len(rots), yaw_candidates, pr)
    rots = np.einsum("ji,kjl,lm->kim", lt, _yaw_turns(yaws, rots, axis), ls)  # L_t^T Y_k L_s
    alts = FREE_SPACE_ALTERNATIVES if free_space_rivals and scorer == "sc2" else 0
    tp, tf = (None, None) if described is None else described
    again = _Again(
        model, src, tgt, voxel_size, tp, tf, ti, num_points, d, seed, scorer, alts, sample, grids
    )
    cands = _Candidates(again, rots)
    how = {"rounds": rounds, "free_space": free_space, "rivals": free_space_rivals}
    base = {"ups": ups, "yaws": yaws, "prior": pr}
    first = _prior_first(len(rots), pr) if yaw_candidates == "staged" else None
    if first is not None:
        stage = cands.stage(first, None, **how, single=True)
        if confident(stage.kept.scored):
            return cands.result(stage, desc_s, both, partnered, base, early=True)
    stage = cands.stage(list(range(len(rots))), prior_yaws, **how)
    return cands.result(stage, desc_s, both, partnered, base)


def confident(s: Scored) -> bool:
    """At least ``CONFIDENT_SHARE`` of the estimate's matches (and ``CONFIDENT_INLIERS``)
    are its inliers."""
    return s.count >= CONFIDENT_INLIERS and s.count >= CONFIDENT_SHARE * len(s.correspondences)


def _stopped(s: Scored) -> bool:
    """Whether the score's sc2 stopped after its sampled first pass."""
    return bool(getattr(s.result, "sampled", False))


def _reusable(known: Scored | None, sample: int) -> bool:
    """Whether a score made before answers a request with ``sample``: any does for a
    sampled one; only one that did not stop at its sample does for a full one."""
    return known is not None and (bool(sample) or not _stopped(known))


def _prior_first(steps: int, pr: YawPrior | None) -> list[int] | None:
    """The staged search's first candidates: the grid yaws nearest the wall prior's (the
    higher peak first; None when the prior is not usable)."""
    if pr is None or not pr.usable:
        return None
    return list(_prior_steps(steps, pr))


def _prior_steps(steps: int, pr: YawPrior) -> dict[int, float]:
    """Each grid index (of ``steps``) nearest one of the prior's yaws, with the first such
    yaw (the higher peak first), in that order."""
    out: dict[int, float] = {}
    for y in pr.yaws:
        out.setdefault(int(np.round(y / (360.0 / steps))) % steps, y)
    return out


@dataclass
class _Stage:
    """One pass over some candidates: the kept track, the re-oriented ones, every
    candidate's full and coarse score (0 where not scored or not described) and the
    free-space violations of the kept estimate (with ``free_space``)."""

    kept: _Track
    tracks: list[_Track]
    scores: list[int]
    coarse: list[int]
    violations: int | None = None


class _Candidates:
    """The yaw candidates ``rots`` of one search, each described, coarse-scored and scored
    in full at most once (each score draws from its candidate's own seed, so a candidate's
    score does not depend on the stage that made it, and a copy's features do not depend on
    the batch it was described in)."""

    def __init__(self, again: _Again, rots: np.ndarray) -> None:
        """``again``: the settings, with the target's description where already made."""
        self.again, self.rots = again, rots
        self.copies: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        self.coarse: dict[int, int] = {}
        self.full: dict[int, Scored] = {}

    def describe(self, ks: list[int]) -> None:
        """Describes the candidates of ``ks`` not yet described, in one batch."""
        a = self.again
        new = [k for k in ks if k not in self.copies]
        if not new:
            return
        copies = [(a.src @ self.rots[k].T).astype(np.float32) for k in new]
        told = None if a.tp is None else (a.tp, a.tf)
        pts, feats, tp, tfs = _features(a.model, copies, a.tgt, a.voxel_size, told, a.grids)
        for i, k in enumerate(new):
            self.copies[k] = (pts[i], feats[i], tfs[i])
        if a.tp is None:  # the target's description (an Interaction T.'s: unused)
            self.again = replace(a, tp=tp, tf=tfs[0])

    def score(self, k: int, coarse: bool = False, sample: int = 0) -> Scored:
        """Candidate ``k``'s coarse or full score (``sample``: sc2's stopping first pass; a
        score that stopped there is made again in full when a full one is asked for)."""
        a, (pts, feats, tf) = self.again, self.copies[k]
        if coarse:
            m = min(COARSE_POINTS, a.num_points)
            return _score(pts, feats, a.tp, tf, a.ti[:m], m, a.distance, [a.seed, 8, k])
        if not _reusable(self.full.get(k), sample):
            self.full[k] = a.full_score(pts, feats, tf, [a.seed, 9, k], sample)
        return self.full[k]

    def track(self, k: int) -> _Track:
        pts, feats, tf = self.copies[k]
        return _Track(k, self.rots[k], self.full[k], pts, feats, tf)

    def stage(
        self,
        ks: list[int],
        far: list[float] | None,
        *,
        rounds: int,
        free_space: bool,
        rivals: bool,
        single: bool = False,
    ) -> _Stage:
        """The search over the candidates ``ks`` (``far``: grid neighbours when None):
        coarse scores, the full scores of a clear winner or of all, re-orientation of the
        winner (and of a far rival when undecided) and, with ``free_space``, the least
        violating of the pool. ``single``: only the coarse winner is scored in full and
        re-oriented, and only when ``FIRST_STAGE_FLOOR`` of its matches are inliers (the
        staged search's first stage, which only asks whether it is confident)."""
        self.describe(ks)
        for k in ks:
            if k not in self.coarse:
                self.coarse[k] = self.score(k, coarse=True).count
        sub = [self.coarse[k] for k in ks]
        full = [ks[int(np.argmax(sub))]] if single else [ks[i] for i in _to_score(sub, far)]
        sample = self.again.sample if single else 0
        for k in full:
            self.score(k, sample=sample)
        f = self.full[full[0]]
        if single and f.count < FIRST_STAGE_FLOOR * len(f.correspondences):
            rounds = 0  # hopeless: not worth a re-orientation
        inner = [self.full[k].count if k in full else 0 for k in ks]
        best = int(np.argmax(inner))  # ties: the first
        starts = [ks[best]]
        rival = _rival(inner, best, far)
        if len(full) == len(ks) and rival is not None:  # undecided: re-orient the rival too
            starts.append(ks[rival])
        tracks = [self.track(k) for k in starts]
        a = self.again
        kept = a.reorient(tracks, rounds, sample)
        n = len(self.rots)
        scores = [self.full[k].count if k in full else 0 for k in range(n)]
        coarse = [self.coarse[k] if k in ks else 0 for k in range(n)]
        if not free_space:
            return _Stage(kept, tracks, scores, coarse)
        running = [ks[i] for i in _in_the_running(sub, [ks.index(k) for k in full])]
        scored = full + (running if rivals and not single else [])
        pool = tracks + [
            _Track(k, self.rots[k], self.score(k, sample=sample), *self.copies[k]) for k in scored
        ]
        kept, fewest = _least_free_space(pool, a.src, a.tgt, a.voxel_size, a.distance)
        return _Stage(kept, tracks, scores, coarse, fewest)

    def result(
        self,
        stage: _Stage,
        desc_s: tuple[np.ndarray, np.ndarray] | None,
        both: tuple[Up | None, Up | None],
        partnered: bool,
        base: dict[str, Any],
        early: bool = False,
    ) -> SearchResult:
        """The stage's kept track as the search's result (``desc_s``: the unturned
        source's description; ``both``: the two up estimates, for its ``described``)."""
        a = self.again
        assert a.tp is not None and a.tf is not None
        made = (desc_s, None if partnered else (a.tp, a.tf))
        return _result(
            stage.kept,
            stage.tracks,
            a.tp,
            stage.scores,
            coarse=stage.coarse,
            described=tuple(_described(m, u) for m, u in zip(made, both, strict=True)),
            violations=stage.violations,
            early=early,
            **base,
        )


def _up(cloud: np.ndarray, voxel_size: float, axis: int, known: Described | None) -> Up:
    """The cloud's up estimate: the known one when there is one (same voxels, same axis)."""
    from .up import estimate_up

    if known is not None and known.up is not None:
        return known.up
    return estimate_up(cloud, voxel_size, axis)


def _described(made: tuple[np.ndarray, np.ndarray] | None, up: Up | None) -> Described | None:
    """A :class:`Described` of voxels and features (None when not made) with its up."""
    return None if made is None else Described(made[0], made[1], up)


def _candidates(
    steps: int, kind: str, pr: YawPrior | None
) -> tuple[list[float], list[float] | None]:
    """The yaws to search (degrees) and, when they are the wall prior's own, those yaws
    again (for :func:`_far`; None: the grid's neighbours): ``"grid"`` the ``steps`` grid;
    ``"walls"`` the prior's yaws; ``"snapped"`` the grid with each of the prior's yaws in
    place of the grid yaw nearest it (within half a step; the higher peak first). Both
    fall back to the grid when the prior is not usable."""
    grid = grid_yaws(steps)
    if kind in ("grid", "staged") or pr is None or not pr.usable:
        return grid, None
    if kind == "walls":
        return list(pr.yaws), list(pr.yaws)
    for k, y in _prior_steps(steps, pr).items():
        grid[k] = y % 360.0
    return grid, None


def _yaw_turns(yaws: list[float], grid_rots: np.ndarray, axis: int) -> np.ndarray:
    """(len(yaws), 3, 3) turns by ``yaws`` (degrees): a grid yaw takes its matrix of
    ``grid_rots`` (:func:`yaw_rotations`), exactly, any other :func:`yaws_about`'s."""
    grid = grid_yaws(len(grid_rots))
    return np.stack(
        [grid_rots[grid.index(y)] if y in grid else yaws_about([y], axis)[0] for y in yaws]
    )


def wall_prior(ups: tuple[Up, Up], ls: np.ndarray, lt: np.ndarray, axis: int) -> YawPrior:
    """The wall prior (:mod:`lahnet_rs.yaw`) of the source and the target from their
    planar normals (``ups``), each turned by its levelling (``ls``, ``lt``)."""
    from .yaw import prior, wall_histogram

    su, tu = ups
    return prior(wall_histogram(su.normals, ls, axis), wall_histogram(tu.normals, lt, axis))


def _least_free_space(
    pool: list[_Track], src: np.ndarray, tgt: np.ndarray, voxel_size: float, margin: float
) -> tuple[_Track, int | None]:
    """Of the tracks with at least ``FREE_SPACE_SHARE`` of the most inliers, the one with the
    fewest free-space violations (ties: the first) and that count; the first track and None
    when no estimate has 3 inliers."""
    from .freespace import least_violating
    from .geometry import voxel_downsample

    firsts: dict[int, _Track] = {}  # a track not re-oriented shares its candidate's score
    for t in pool:
        firsts.setdefault(id(t.scored), t)
    pool = [u for t in firsts.values() for u in (t, *_runner_ups(t))]
    sv = voxel_downsample(src, voxel_size)
    cands = [(t.scored.count, unturned(t.scored.transform, t.rot)) for t in pool]
    i, v = least_violating(sv, tgt, cands, margin, FREE_SPACE_SHARE)
    return (pool[0], None) if i is None else (pool[i], v)


def _runner_ups(t: _Track) -> list[_Track]:
    """The track's sc2 runner-up hypotheses as tracks of their own: the same copy,
    samples and matches, another estimate (whose ``alternatives`` are dropped)."""
    res = t.scored.result
    if not isinstance(res, Sc2Result):
        return []
    out = []
    for a in res.alternatives:
        scored = replace(t.scored, count=int(a.inliers.sum()), result=res.with_fit(a))
        out.append(replace(t, scored=scored, history=[]))
    return out


def unturned(transform: np.ndarray, rotation: np.ndarray) -> np.ndarray:
    """An estimate for the source turned by ``rotation`` as a map of the source itself."""
    turn = np.eye(4)
    turn[:3, :3] = rotation
    return transform @ turn


def _result(
    kept: _Track,
    tracks: list[_Track],
    tp: np.ndarray,
    scores: list[int],
    *,
    coarse: list[int] | None = None,
    ups: tuple[Up, Up] | None = None,
    yaws: list[float] | None = None,
    prior: YawPrior | None = None,
    described: tuple[Described | None, Described | None] | None = None,
    shortcut: bool = False,
    violations: int | None = None,
    early: bool = False,
) -> SearchResult:
    """The kept track as a :class:`SearchResult`, its points back in the source's frame:
    ``x = R^T x'`` for the rotated copy ``x' = R x``."""
    return SearchResult(
        src_points=(kept.sp @ kept.rot).astype(np.float32),
        src_features=kept.sf,
        tgt_points=tp,
        tgt_features=kept.tf,
        index=kept.start,
        scores=scores,
        coarse_scores=coarse,
        rotation=kept.rot,
        reorient_scores=[t.history for t in tracks],
        ups=ups,
        yaws=yaws,
        prior=prior,
        described=described,
        scored=kept.scored,
        shortcut=shortcut,
        violations=violations,
        early=early,
    )
