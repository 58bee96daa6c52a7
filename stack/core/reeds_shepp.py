"""Minimum-time trajectories of the unicycle with bounded inputs: Reeds-Shepp curves (section 11.5.5, Fig. 11.11/11.12).

The chapter's sufficient family for (11.13) under (11.53): the 48 words of its nine groups, solved in closed form with
the problem's symmetries, the shortest being the optimum; `batch_lengths` and `shortest_length` give lengths only.
Derivation: docs/planning.md#reeds-shepp
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from stack.core.geometry import Pose2D, wrap_angle
from stack.core.odometry import step_exact
from stack.core.trajectory import Trajectory

Array = NDArray[np.float64]

PI = math.pi
TWO_PI = 2.0 * math.pi
HALF_PI = 0.5 * math.pi
# A free arc computed as -1e-14 is a zero arc, not a full turn: representatives lie in [-ANGLE_EPS, 2 pi - ANGLE_EPS).
ANGLE_EPS = 1e-10
# Slack on the existence conditions (squared distances between turning centres, in units of R^2, and cosines); the
# endpoint error it can introduce is below 1e-10 R.
EXIST_TOL = 1e-10
GROUPS = ("I", "II", "III", "IV", "V", "VI", "VII", "VIII", "IX")

MAX_SAMPLES = 1_000_000  # samples of one trajectory at most: 2.8 h at the default 10 ms


class Segment(NamedTuple):
    kind: str  # "L", "R" (arcs, turning centre left / right) or "S" (straight)
    length: float  # signed, in units of the turning radius (arc: turning angle); negative = backward


# ---------------------------------------------------------------------------------------------------------------
# Scalar closed forms. Each base family maps a goal (x, y, phi, sin phi, cos phi), in the start frame and in units of
# R, to candidates (index of the base word, signed lengths of that word).


def _pos(a: float) -> float:
    """Representative of the angle a (mod 2 pi) in [-ANGLE_EPS, 2 pi - ANGLE_EPS]: a forward free arc."""
    if -ANGLE_EPS <= a < TWO_PI - ANGLE_EPS:  # already one: keep it exact (a zero arc stays 0.0)
        return a
    return wrap_angle(a - PI + ANGLE_EPS) + PI - ANGLE_EPS


def _neg(a: float) -> float:
    """Representative of a (mod 2 pi) in [-2 pi + ANGLE_EPS, ANGLE_EPS): a backward free arc."""
    return -_pos(-a)


Candidate = tuple[int, tuple[float, ...]]


def _lsl(x: float, y: float, phi: float, s: float, c: float) -> list[Candidate]:
    """L+S+L+ (8.1): the L centres differ by e (cos t, sin t)."""
    xi, eta = x - s, y - 1.0 + c
    t = _pos(math.atan2(eta, xi))
    return [(0, (t, math.sqrt(xi * xi + eta * eta), _pos(phi - t)))]


def _lsr(x: float, y: float, phi: float, s: float, c: float) -> list[Candidate]:
    """L+S+R+ (8.2): start L centre to goal R centre = rotation by t of (e, -2)."""
    xi, eta = x + s, y - 1.0 - c
    rho2 = xi * xi + eta * eta
    if rho2 < 4.0 - EXIST_TOL:
        return []
    e = math.sqrt(max(rho2 - 4.0, 0.0))
    t = _pos(math.atan2(eta, xi) + math.atan2(2.0, e))
    return [(0, (t, e, _pos(t - phi)))]


def _lrl(x: float, y: float, phi: float, s: float, c: float) -> list[Candidate]:
    """L+R-L+ and L+R-L- (8.3, 8.4): L centres at distance 4 |sin(u/2)|, u in [-pi, 0]."""
    xi, eta = x - s, y - 1.0 + c
    q = math.sqrt(xi * xi + eta * eta) / 4.0
    if q > 1.0 + EXIST_TOL:
        return []
    u = -2.0 * math.asin(min(q, 1.0))
    t = _pos(math.atan2(eta, xi) + 0.5 * u + PI)
    v = phi - t + u
    return [(0, (t, u, _pos(v))), (1, (t, u, _neg(v)))]


def _lrlr_iv(x: float, y: float, phi: float, s: float, c: float) -> list[Candidate]:
    """L+R+L-R- (8.7), C_a C_u | C_u C_e: R centres differ by 2 (2 cos u - 1) e(t - u); both roots, u in [0, pi]."""
    xi, eta = x + s, y - 1.0 - c
    rho = math.sqrt(xi * xi + eta * eta)
    th = math.atan2(eta, xi)
    out: list[Candidate] = []
    ca = 0.25 * (2.0 + rho)  # 2 cos u - 1 = rho / 2 >= 0, u in [0, pi/3]
    if ca <= 1.0 + EXIST_TOL:
        u = math.acos(min(ca, 1.0))
        t = _pos(th + u + HALF_PI)
        out.append((0, (t, u, -u, _neg(t - 2.0 * u - phi))))
    cb = 0.25 * (2.0 - rho)  # 2 cos u - 1 = -rho / 2 <= 0, u in [pi/3, pi]
    if cb >= -1.0 - EXIST_TOL:
        u = math.acos(max(cb, -1.0))
        t = _pos(th + u - HALF_PI)
        out.append((0, (t, u, -u, _neg(t - 2.0 * u - phi))))
    return out


def _lrlr_v(x: float, y: float, phi: float, s: float, c: float) -> list[Candidate]:
    """L+R-L-R+ (8.8), C_a | C_u C_u | C_e: |R centre difference|^2 = 20 - 16 cos u, u in [0, pi]."""
    xi, eta = x + s, y - 1.0 - c
    cu = (20.0 - xi * xi - eta * eta) / 16.0
    if cu > 1.0 + EXIST_TOL or cu < -1.0 - EXIST_TOL:
        return []
    cu = min(max(cu, -1.0), 1.0)
    u = math.acos(cu)
    t = _pos(math.atan2(eta, xi) - math.atan2(2.0 * cu - 4.0, -2.0 * math.sqrt(1.0 - cu * cu)))
    return [(0, (t, -u, -u, _pos(t - phi)))]


def _lrslr(x: float, y: float, phi: float, s: float, c: float) -> list[Candidate]:
    """L+R-S-L-R+ (8.11), C_a | C_pi/2 S_e C_pi/2 | C_b: R centres differ by a rotation by t of (-2, e - 4), e <= 0."""
    xi, eta = x + s, y - 1.0 - c
    rho2 = xi * xi + eta * eta
    if rho2 < 20.0 - EXIST_TOL:
        return []
    r = math.sqrt(max(rho2 - 4.0, 16.0))
    t = _pos(math.atan2(eta, xi) + math.atan2(r, -2.0))
    return [(0, (t, -HALF_PI, 4.0 - r, -HALF_PI, _pos(t - phi)))]


def _lrsl(x: float, y: float, phi: float, s: float, c: float) -> list[Candidate]:
    """L+R-S-L- (8.9), C_a | C_pi/2 S_e C_b: L centres differ by a rotation by t of (-2, e - 2), e <= 0."""
    xi, eta = x - s, y - 1.0 + c
    rho2 = xi * xi + eta * eta
    if rho2 < 8.0 - EXIST_TOL:
        return []
    r = math.sqrt(max(rho2 - 4.0, 4.0))
    t = _pos(math.atan2(eta, xi) + math.atan2(r, -2.0))
    return [(0, (t, -HALF_PI, 2.0 - r, _neg(phi - t - HALF_PI)))]


def _lrsr(x: float, y: float, phi: float, s: float, c: float) -> list[Candidate]:
    """L+R-S-R- (8.9), C_a | C_pi/2 S_e C_b: start L to goal R centre = rotation by t of (0, e - 2), e <= 0."""
    xi, eta = x + s, y - 1.0 - c
    rho = math.sqrt(xi * xi + eta * eta)
    if rho < 2.0 - EXIST_TOL:
        return []
    t = _pos(math.atan2(eta, xi) + HALF_PI)
    return [(0, (t, -HALF_PI, min(2.0 - rho, 0.0), _neg(t + HALF_PI - phi)))]


@dataclass(frozen=True)
class _Family:
    solve: Callable[[float, float, float, float, float], list[Candidate]]
    base_words: tuple[str, ...]
    base_groups: tuple[str, ...]
    backwards: bool  # whether running the base words backwards gives new words


_FAMILIES = (
    _Family(_lrl, ("L+R-L+", "L+R-L-"), ("I", "II"), True),
    _Family(_lrlr_iv, ("L+R+L-R-",), ("IV",), False),
    _Family(_lrlr_v, ("L+R-L-R+",), ("V",), False),
    _Family(_lrslr, ("L+R-S-L-R+",), ("VI",), False),
    _Family(_lrsl, ("L+R-S-L-",), ("VII",), True),
    _Family(_lrsr, ("L+R-S-R-",), ("VII",), True),
    _Family(_lsl, ("L+S+L+",), ("IX",), False),
    _Family(_lsr, ("L+S+R+",), ("IX",), False),
)
_REVERSED_GROUP = {"I": "I", "II": "III", "VII": "VIII"}


def _split(word: str) -> list[str]:
    return [word[i:i + 2] for i in range(0, len(word), 2)]


def _transform_word(word: str, timeflip: bool, reflect: bool, backwards: bool) -> str:
    parts = _split(word)
    if backwards:
        parts.reverse()
    if reflect:
        parts = [{"L": "R", "R": "L", "S": "S"}[p[0]] + p[1] for p in parts]
    if timeflip:
        parts = [p[0] + {"+": "-", "-": "+"}[p[1]] for p in parts]
    return "".join(parts)


class _Transform(NamedTuple):
    timeflip: bool
    reflect: bool
    backwards: bool


class _Sequence(NamedTuple):
    word: str
    group: str
    family: int
    transform: _Transform
    candidate: int  # index of the base word in the family


def _build_sequences() -> tuple[_Sequence, ...]:
    found: dict[str, _Sequence] = {}
    for f, family in enumerate(_FAMILIES):
        for backwards in (False, True) if family.backwards else (False,):
            for timeflip in (False, True):
                for reflect in (False, True):
                    tr = _Transform(timeflip, reflect, backwards)
                    for k, (base, group) in enumerate(zip(family.base_words, family.base_groups, strict=True)):
                        word = _transform_word(base, timeflip, reflect, backwards)
                        grp = _REVERSED_GROUP[group] if backwards else group
                        found.setdefault(word, _Sequence(word, grp, f, tr, k))
    return tuple(sorted(found.values(), key=lambda q: GROUPS.index(q.group)))


SEQUENCES = _build_sequences()
WORDS: tuple[str, ...] = tuple(q.word for q in SEQUENCES)  # the 48 sequences, by group I..IX
GROUP_OF: dict[str, str] = {q.word: q.group for q in SEQUENCES}
_BY_WORD = {q.word: q for q in SEQUENCES}
# (family, transform) pairs to evaluate, with the sequences each one yields per candidate index
_PLAN: tuple[tuple[int, _Transform, dict[int, _Sequence]], ...] = tuple(
    (f, tr, {q.candidate: q for q in SEQUENCES if q.family == f and q.transform == tr})
    for f, tr in dict.fromkeys((q.family, q.transform) for q in SEQUENCES)
)


def _transform_goal(x: float, y: float, phi: float, tr: _Transform) -> tuple[float, float, float, float, float]:
    if tr.timeflip:
        x, phi = -x, -phi
    if tr.reflect:
        y, phi = -y, -phi
    s, c = math.sin(phi), math.cos(phi)
    if tr.backwards:
        x, y = x * c + y * s, x * s - y * c
    return x, y, phi, s, c


def _back(lengths: tuple[float, ...], tr: _Transform) -> tuple[float, ...]:
    """Lengths of the base word solving the transformed goal -> lengths of the transformed word solving the goal."""
    if tr.backwards:
        lengths = lengths[::-1]
    if tr.timeflip:
        lengths = tuple(-a for a in lengths)
    return lengths


def _local_goal(start: Pose2D, goal: Pose2D, radius: float) -> tuple[float, float, float]:
    g = Pose2D(*goal).relative_to(Pose2D(*start))
    return g.x / radius, g.y / radius, g.theta


def _check_positive(name: str, value: float) -> float:
    value = float(value)
    if not (math.isfinite(value) and value > 0.0):
        raise ValueError(f"{name} must be finite and > 0, got {value!r}")
    return value


# ---------------------------------------------------------------------------------------------------------------
# Paths


@dataclass(frozen=True)
class RSPath:
    """A Reeds-Shepp path from `start` to `goal`: `word` (e.g. "L+R-L+"), one signed `Segment` per letter."""

    word: str
    group: str  # I .. IX, the chapter's table
    segments: tuple[Segment, ...]
    radius: float  # [m], R = v_max / w_max
    start: Pose2D
    goal: Pose2D

    @property
    def length(self) -> float:
        """Path length [m]."""
        return self.radius * sum(abs(seg.length) for seg in self.segments)

    def _check_speeds(self, v_max: float, w_max: float) -> None:
        _check_positive("v_max", v_max)
        _check_positive("w_max", w_max)
        if not math.isclose(v_max / w_max, self.radius, rel_tol=1e-9):
            raise ValueError(f"v_max / w_max = {v_max / w_max} m does not match the path's radius {self.radius} m")

    def controls(self, v_max: float, w_max: float) -> list[tuple[float, float, float]]:
        """(v, w, duration) of each segment at full speed: |v| = v_max, |w| = w_max on arcs, w = 0 on segments."""
        self._check_speeds(v_max, w_max)
        out = []
        for seg in self.segments:
            direction = 1.0 if seg.length >= 0.0 else -1.0
            turn = {"L": 1.0, "R": -1.0, "S": 0.0}[seg.kind]
            out.append((direction * v_max, direction * turn * w_max, abs(seg.length) * self.radius / v_max))
        return out

    def durations(self, v_max: float, w_max: float) -> list[float]:
        """Duration [s] of each segment: |angle| / w_max on arcs, distance / v_max on segments."""
        return [d for _, _, d in self.controls(v_max, w_max)]

    def duration(self, v_max: float, w_max: float) -> float:
        """t_f - t_i [s] = length / v_max."""
        return math.fsum(self.durations(v_max, w_max))

    def poses(self) -> list[Pose2D]:
        """Start pose and the pose at the end of each segment, by exact integration (the last one is the goal)."""
        out = [Pose2D(*self.start)]
        for seg in self.segments:
            ds = seg.length * self.radius
            out.append(step_exact(out[-1], ds, {"L": 1.0, "R": -1.0, "S": 0.0}[seg.kind] * seg.length))
        return out

    def trajectory(self, v_max: float, w_max: float, dt: float) -> Trajectory:
        """Samples every <= dt [s] (segment ends are samples), each by exact integration from its segment's start.

        v[k], w[k] are the inputs held over [t[k], t[k+1]), so replaying them with exact integration reproduces the
        samples; the last sample is the goal (and carries the last segment's inputs). theta is continuous.
        """
        _check_positive("dt", dt)
        controls = [(v, w, dur, max(1, math.ceil(dur / dt - 1e-9))) for v, w, dur in self.controls(v_max, w_max)
                    if dur > 0.0]  # each segment's sample count n
        samples = sum(n for *_vwd, n in controls)
        if samples > MAX_SAMPLES:
            raise ValueError(f"the path takes {sum(d for _v, _w, d, _n in controls):.4g} s: {samples:.3g} samples at "
                             f"dt = {dt:g} s, more than {MAX_SAMPLES:,} (a goal too far, or bounds too small)")
        t_list, x_list, y_list, th_list = [0.0], [self.start.x], [self.start.y], [float(self.start.theta)]
        v_list: list[float] = []
        w_list: list[float] = []
        pose, theta, t0 = Pose2D(*self.start), float(self.start.theta), 0.0
        for v, w, dur, n in controls:
            for k in range(1, n + 1):
                tau = dur * k / n
                if not t0 + tau > t_list[-1]:  # a segment too short to advance the clock (e.g. a 1e-20 rad arc)
                    continue
                p = step_exact(pose, v * tau, w * tau)
                t_list.append(t0 + tau)
                x_list.append(p.x)
                y_list.append(p.y)
                th_list.append(theta + w * tau)
                v_list.append(v)
                w_list.append(w)
            pose = step_exact(pose, v * dur, w * dur)
            theta += w * dur
            t0 += dur
        if len(t_list) == 1:  # zero-length path: the robot stays put
            return Trajectory(np.zeros(2), np.full(2, self.start.x), np.full(2, self.start.y),
                              np.full(2, float(self.start.theta)), np.zeros(2), np.zeros(2))
        v_list.append(v_list[-1])
        w_list.append(w_list[-1])
        # land exactly on the goal: the integrated end differs from it by rounding only (< 1e-9 R)
        x_list[-1], y_list[-1] = self.goal.x, self.goal.y
        th_list[-1] = th_list[-1] + wrap_angle(self.goal.theta - th_list[-1])
        return Trajectory(*(np.asarray(a, dtype=np.float64) for a in (t_list, x_list, y_list, th_list, v_list, w_list)))


def _make_path(q: _Sequence, lengths: tuple[float, ...], radius: float, start: Pose2D, goal: Pose2D) -> RSPath:
    segs = tuple(Segment(p[0], a) for p, a in zip(_split(q.word), lengths, strict=True))
    return RSPath(q.word, q.group, segs, radius, Pose2D(*start), Pose2D(*goal))


def _best(cands: list[tuple[float, ...]]) -> tuple[float, ...] | None:
    return min(cands, key=lambda ls: sum(abs(a) for a in ls)) if cands else None


def solve_word(word: str | int, start: Pose2D, goal: Pose2D, radius: float) -> RSPath | None:
    """The sequence solver of one of the 48 words (by name, e.g. "L+R-S-L-", or by index in WORDS), or None."""
    radius = _check_positive("radius", radius)
    q = (SEQUENCES[word] if 0 <= word < len(SEQUENCES) else None) if isinstance(word, int) else _BY_WORD.get(word)
    if q is None:
        raise ValueError(f"unknown Reeds-Shepp word {word!r}; the 48 words are {WORDS}")
    x, y, phi = _local_goal(start, goal, radius)
    cands = [ls for k, ls in _FAMILIES[q.family].solve(*_transform_goal(x, y, phi, q.transform)) if k == q.candidate]
    best = _best(cands)
    return None if best is None else _make_path(q, _back(best, q.transform), radius, start, goal)


def all_paths(start: Pose2D, goal: Pose2D, radius: float) -> list[RSPath]:
    """Every one of the 48 sequences that joins start and goal (the shortest path of each word), in WORDS order."""
    radius = _check_positive("radius", radius)
    x, y, phi = _local_goal(start, goal, radius)
    found: dict[str, tuple[_Sequence, tuple[float, ...]]] = {}
    for f, tr, seqs in _PLAN:
        for k, ls in _FAMILIES[f].solve(*_transform_goal(x, y, phi, tr)):
            q = seqs.get(k)
            if q is None:
                continue
            ls = _back(ls, tr)
            if q.word not in found or sum(map(abs, ls)) < sum(map(abs, found[q.word][1])):
                found[q.word] = (q, ls)
    return [_make_path(*found[w], radius, start, goal) for w in WORDS if w in found]


def shortest_path(start: Pose2D, goal: Pose2D, radius: float) -> RSPath:
    """The shortest Reeds-Shepp path (ties: first in WORDS order). start == goal gives a zero-length path."""
    return min(all_paths(start, goal, radius), key=lambda p: p.length)


def shortest_path_for_unicycle(start: Pose2D, goal: Pose2D, v_max: float, w_max: float) -> RSPath:
    """Minimum-time path of the chapter's sufficient family for |v| <= v_max, |w| <= w_max: radius v_max / w_max."""
    return shortest_path(start, goal, _check_positive("v_max", v_max) / _check_positive("w_max", w_max))


class MinimumTimePlan(NamedTuple):
    word: str
    group: str
    durations: list[float]  # [s], one per segment
    duration: float  # [s]
    trajectory: Trajectory
    path: RSPath


def plan_minimum_time(start: Pose2D, goal: Pose2D, v_max: float, w_max: float, dt: float = 0.01) -> MinimumTimePlan:
    """Section 11.5.5: the optimal word, its segment durations and the trajectory sampled every <= dt [s]."""
    path = shortest_path_for_unicycle(start, goal, v_max, w_max)
    return MinimumTimePlan(path.word, path.group, path.durations(v_max, w_max), path.duration(v_max, w_max),
                           path.trajectory(v_max, w_max, dt), path)


# ---------------------------------------------------------------------------------------------------------------
# Lengths only: a scalar fast path and its numpy twin. Both evaluate, on the 8 transformed goals, the same closed forms
# as the sequence solvers (free arcs with either sign where the family allows it) and keep the minimum. A free arc
# (a + _EPS) % TWO_PI - _EPS is _pos(a) inlined (a function call costs more); math's functions get short module names.

_sqrt, _atan2, _acos, _asin = math.sqrt, math.atan2, math.acos, math.asin
_EPS = ANGLE_EPS
_Centres = tuple[float, float, float, float, float]  # (xa, ya, xb, yb, phi) of one transformed goal


def _centres(x: float, y: float, phi: float) -> list[_Centres]:
    """For the 8 transformed goals (time flip, reflection, then the 4 run backwards): the goal's L centre (xa, ya) and
    R centre (xb, yb) relative to the start's L centre, and the goal heading."""
    s, c = math.sin(phi), math.cos(phi)
    rows = ((x, y, phi, s), (-x, y, -phi, -s), (x, -y, -phi, -s), (-x, -y, phi, s))
    rows += tuple((x0 * c + y0 * s0, x0 * s0 - y0 * c, p, s0) for x0, y0, p, s0 in rows)
    cm1, cp1 = c - 1.0, -1.0 - c
    return [(x0 - s0, y0 + cm1, x0 + s0, y0 + cp1, p) for x0, y0, p, s0 in rows]


def _csc_units(geo: list[_Centres], turn: float) -> float:
    """The shortest L+S+L+ and L+S+R+ (group IX) of the first 4 goals: a good first bound for the other families."""
    best = math.inf
    for xa, ya, xb, yb, p in geo[:4]:
        ra = _sqrt(xa * xa + ya * ya)
        if ra + (p + _EPS) % TWO_PI - _EPS < best:  # L+S+L+: t + v = phi mod 2 pi
            t = (_atan2(ya, xa) + _EPS) % TWO_PI - _EPS
            best = min(best, t + ra + (p - t + _EPS) % TWO_PI - _EPS)
        rb2 = xb * xb + yb * yb
        if rb2 >= 4.0 - EXIST_TOL:  # L+S+R+: t - v = phi mod 2 pi
            e = _sqrt(max(rb2 - 4.0, 0.0))
            if e + turn < best:
                t = (_atan2(yb, xb) + _atan2(2.0, e) + _EPS) % TWO_PI - _EPS
                best = min(best, t + e + (t - p + _EPS) % TWO_PI - _EPS)
    return best


def _lrlr_iv_units(xb: float, yb: float, rb: float, p: float, best: float) -> float:
    """`best` lowered by L+R+L-R- (group IV), both roots: t + |v| = phi + 2u mod 2 pi."""
    if rb > 6.0 + EXIST_TOL:
        return best
    thb = None
    ca = 0.25 * (2.0 + rb)
    if ca <= 1.0 + EXIST_TOL:
        u = _acos(min(ca, 1.0))
        if 2.0 * u + (p + 2.0 * u + _EPS) % TWO_PI - _EPS < best:
            thb = _atan2(yb, xb)
            t = (thb + u + HALF_PI + _EPS) % TWO_PI - _EPS
            best = min(best, t + 2.0 * u + (2.0 * u + p - t + _EPS) % TWO_PI - _EPS)
    u = _acos(max(0.25 * (2.0 - rb), -1.0))
    if 2.0 * u + (p + 2.0 * u + _EPS) % TWO_PI - _EPS < best:
        thb = _atan2(yb, xb) if thb is None else thb
        t = (thb + u - HALF_PI + _EPS) % TWO_PI - _EPS
        best = min(best, t + 2.0 * u + (2.0 * u + p - t + _EPS) % TWO_PI - _EPS)
    return best


def _r_centre_units(xb: float, yb: float, p: float, turn: float, best: float, first_four: bool) -> float:
    """`best` lowered by the families on the goal's R centre: L+R+L-R- (IV), L+R-L-R+ (V) and L+R-S-L-R+ (VI) for the
    first 4 goals (`first_four`), L+R-S-R- (VII, VIII run backwards) for all 8."""
    rb2 = xb * xb + yb * yb
    rb = _sqrt(rb2)
    thb = None
    if first_four:
        best = _lrlr_iv_units(xb, yb, rb, p, best)
        cu = (20.0 - rb2) / 16.0  # L+R-L-R+: t - v = phi mod 2 pi
        if -1.0 - EXIST_TOL <= cu <= 1.0 + EXIST_TOL:
            cu = min(max(cu, -1.0), 1.0)
            u = _acos(cu)
            if 2.0 * u + turn < best:
                thb = _atan2(yb, xb)
                t = (thb - _atan2(2.0 * cu - 4.0, -2.0 * _sqrt(1.0 - cu * cu)) + _EPS) % TWO_PI - _EPS
                best = min(best, t + 2.0 * u + (t - p + _EPS) % TWO_PI - _EPS)
        if rb2 >= 20.0 - EXIST_TOL:  # L+R-S-L-R+: t - v = phi mod 2 pi
            r = _sqrt(max(rb2 - 4.0, 16.0))
            if PI + (r - 4.0) + turn < best:
                thb = _atan2(yb, xb) if thb is None else thb
                t = (thb + _atan2(r, -2.0) + _EPS) % TWO_PI - _EPS
                best = min(best, t + PI + (r - 4.0) + (t - p + _EPS) % TWO_PI - _EPS)
    if rb >= 2.0 - EXIST_TOL:  # L+R-S-R-: t + |v| = phi - pi/2 mod 2 pi
        e = max(rb - 2.0, 0.0)
        if HALF_PI + e + (p - HALF_PI + _EPS) % TWO_PI - _EPS < best:
            thb = _atan2(yb, xb) if thb is None else thb
            t = (thb + HALF_PI + _EPS) % TWO_PI - _EPS
            best = min(best, t + HALF_PI + e + (p - t - HALF_PI + _EPS) % TWO_PI - _EPS)
    return best


def _l_centre_units(xa: float, ya: float, p: float, best: float) -> float:
    """`best` lowered by the families on the goal's L centre: L+R-L+ / L+R-L- (I, II; III run backwards) and L+R-S-L-
    (VII, VIII run backwards)."""
    ra2 = xa * xa + ya * ya
    tha = None
    if ra2 <= 16.0 * (1.0 + EXIST_TOL) ** 2:  # L+R-L+ / L+R-L- (backwards L-R-L+): t + v = phi - u mod 2 pi
        u = 2.0 * _asin(min(0.25 * _sqrt(ra2), 1.0))
        if u + abs(wrap_angle(p - u)) < best:
            tha = _atan2(ya, xa)
            t = (tha - 0.5 * u + PI + _EPS) % TWO_PI - _EPS
            v = p - t - u
            best = min(best, t + u + min((v + _EPS) % TWO_PI - _EPS, (_EPS - v) % TWO_PI - _EPS))
    if ra2 >= 8.0 - EXIST_TOL:  # L+R-S-L-: t - |v| = phi - pi/2 mod 2 pi
        r = _sqrt(max(ra2 - 4.0, 4.0))
        if HALF_PI + (r - 2.0) + abs(wrap_angle(p - HALF_PI)) < best:
            tha = _atan2(ya, xa) if tha is None else tha
            t = (tha + _atan2(r, -2.0) + _EPS) % TWO_PI - _EPS
            best = min(best, t + HALF_PI + (r - 2.0) + (t + HALF_PI - p + _EPS) % TWO_PI - _EPS)
    return best


def _length_units(x: float, y: float, phi: float) -> float:
    """Shortest length in units of R for the goal (x, y, phi) in the start frame.

    Same closed forms as the sequence solvers. A family is skipped when a lower bound on its length is no better than
    the best so far: its straight and fixed-arc parts plus the least its free arcs can add up to while turning the
    heading to phi (e.g. L+S+L+ has t + v = phi mod 2 pi with t, v >= 0). That saves the costly angle computations.
    """
    turn = abs(wrap_angle(phi))
    geo = _centres(x, y, phi)
    best = _csc_units(geo, turn)  # CSC first: a good bound for the rest
    for i, (xa, ya, xb, yb, p) in enumerate(geo):
        best = _r_centre_units(xb, yb, p, turn, best, i < 4)
        best = _l_centre_units(xa, ya, p, best)
    return best


def shortest_length(start: Pose2D, goal: Pose2D, radius: float) -> float:
    """Length [m] of the shortest Reeds-Shepp path, without building it (the fast single-query path)."""
    radius = _check_positive("radius", radius)
    dx, dy = goal[0] - start[0], goal[1] - start[1]
    c, s = math.cos(start[2]), math.sin(start[2])
    x, y = (c * dx + s * dy) / radius, (c * dy - s * dx) / radius
    return radius * _length_units(x, y, wrap_angle(goal[2] - start[2]))


def _pos_v(a: Array) -> Array:
    """Vectorised _pos: representative in [-ANGLE_EPS, 2 pi - ANGLE_EPS)."""
    return a - TWO_PI * np.floor((a + ANGLE_EPS) * (1.0 / TWO_PI))


def _exists(arg: Array) -> Array:
    """0 where arg >= -EXIST_TOL, NaN elsewhere (np.fmin then ignores the candidate)."""
    return 0.0 * np.sqrt(arg + EXIST_TOL)


def _lengths_chunk(x: Array, y: Array, phi: Array) -> Array:
    s, c = np.sin(phi), np.cos(phi)
    X4 = np.stack((x, -x, x, -x))
    Y4 = np.stack((y, y, -y, -y))
    P4 = np.stack((phi, -phi, -phi, phi))
    S4 = np.stack((s, -s, -s, s))
    X = np.concatenate((X4, X4 * c + Y4 * S4))
    Y = np.concatenate((Y4, X4 * S4 - Y4 * c))
    P = np.concatenate((P4, P4))
    S = np.concatenate((S4, S4))
    xa, ya, xb, yb = X - S, Y - 1.0 + c, X + S, Y - 1.0 - c
    ra2, rb2 = xa * xa + ya * ya, xb * xb + yb * yb
    ra, rb = np.sqrt(ra2), np.sqrt(rb2)
    tha, thb = np.arctan2(ya, xa), np.arctan2(yb, xb)
    p4, rb2_4, rb_4, thb_4 = P[:4], rb2[:4], rb[:4], thb[:4]
    out: list[Array] = []
    # L+S+L+
    t = _pos_v(tha[:4])
    out.append(t + ra[:4] + _pos_v(p4 - t))
    # L+S+R+
    e = np.sqrt(np.maximum(rb2_4 - 4.0, 0.0))
    t = _pos_v(thb_4 + np.arctan2(2.0, e))
    out.append(t + e + _pos_v(t - p4) + _exists(rb2_4 - 4.0))
    # L+R+L-R-, both roots
    ca = 0.25 * (2.0 + rb_4)
    u = np.arccos(np.minimum(ca, 1.0))
    t = _pos_v(thb_4 + u + HALF_PI)
    out.append(t + 2.0 * u + _pos_v(2.0 * u + p4 - t) + _exists(1.0 - ca))
    cb = 0.25 * (2.0 - rb_4)
    u = np.arccos(np.maximum(cb, -1.0))
    t = _pos_v(thb_4 + u - HALF_PI)
    out.append(t + 2.0 * u + _pos_v(2.0 * u + p4 - t) + _exists(cb + 1.0))
    # L+R-L-R+
    cu = (20.0 - rb2_4) * (1.0 / 16.0)
    ok = _exists(1.0 - cu) + _exists(cu + 1.0)
    cu = np.clip(cu, -1.0, 1.0)
    u = np.arccos(cu)
    t = _pos_v(thb_4 - np.arctan2(2.0 * cu - 4.0, -2.0 * np.sqrt(1.0 - cu * cu)))
    out.append(t + 2.0 * u + _pos_v(t - p4) + ok)
    # L+R-S-L-R+
    r = np.sqrt(np.maximum(rb2_4 - 4.0, 16.0))
    t = _pos_v(thb_4 + np.arctan2(r, -2.0))
    out.append(t + (PI - 4.0) + r + _pos_v(t - p4) + _exists(rb2_4 - 20.0))
    # L+R-L+ / L+R-L- / L-R-L+ (all 8 rows)
    q = 0.25 * ra
    u = 2.0 * np.arcsin(np.minimum(q, 1.0))
    t = _pos_v(tha - 0.5 * u + PI)
    v = P - t - u
    out.append(t + u + np.minimum(_pos_v(v), _pos_v(-v)) + _exists(1.0 - q))
    # L+R-S-L- (all 8 rows)
    r = np.sqrt(np.maximum(ra2 - 4.0, 4.0))
    t = _pos_v(tha + np.arctan2(r, -2.0))
    out.append(t + (HALF_PI - 2.0) + r + _pos_v(t + HALF_PI - P) + _exists(ra2 - 8.0))
    # L+R-S-R- (all 8 rows)
    t = _pos_v(thb + HALF_PI)
    out.append(t + HALF_PI + np.maximum(rb - 2.0, 0.0) + _pos_v(P - t - HALF_PI) + _exists(rb - 2.0))
    best = out[0].min(axis=0)
    for a in out[1:]:
        best = np.fmin(best, np.fmin.reduce(a, axis=0))
    return best


def batch_lengths(starts: ArrayLike, goals: ArrayLike, radius: float, chunk: int = 4096) -> Array:
    """Shortest Reeds-Shepp lengths [m] for N (start, goal) pairs given as (N, 3) arrays of x, y, theta.

    Numpy-vectorised over the batch (processed in chunks of `chunk` queries to stay in cache); equals
    `shortest_length` on each pair.
    """
    radius = _check_positive("radius", radius)
    a, b = np.broadcast_arrays(np.asarray(starts, dtype=np.float64), np.asarray(goals, dtype=np.float64))
    if a.ndim != 2 or a.shape[1] != 3:
        raise ValueError(f"starts and goals must be (N, 3) arrays of x, y, theta, got {a.shape}")
    n = a.shape[0]
    out = np.empty(n)
    with np.errstate(invalid="ignore"):
        for lo in range(0, n, chunk):
            s, g = a[lo:lo + chunk], b[lo:lo + chunk]
            c0, s0 = np.cos(s[:, 2]), np.sin(s[:, 2])
            dx, dy = g[:, 0] - s[:, 0], g[:, 1] - s[:, 1]
            x = (c0 * dx + s0 * dy) / radius
            y = (c0 * dy - s0 * dx) / radius
            out[lo:lo + chunk] = _lengths_chunk(x, y, g[:, 2] - s[:, 2])
    return out * radius

