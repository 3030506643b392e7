"""The limits of every value dexqp accepts, and the checked readers that apply them.

One validation layer: a task file (:mod:`dexqp.io.taskfile`), a result file
(:mod:`dexqp.io.result_files`) and the Python values (:mod:`dexqp.planning.problem`,
:mod:`dexqp.geometry.analytic`) all read their numbers through a :class:`Limit` or an
:class:`IntLimit`, so the same value gets the same one-line :class:`InputError`
wherever it comes from. Each limit is a named constant; docs/limits.md lists them all,
with the reason for each value and what happens past it.

A number is an ``int`` or ``float`` (numpy scalars included, ``bool`` excluded) that
is finite, fits a float (a 400-digit integer does not) and lies in its range. Ranges
are "plausible" ranges: wide enough for any real grasp (an object of 0.1 mm to
100 m, a force of at most 10^6 N), narrow enough that squares and sums of the
values stay finite in double precision (10^6 squared times a few hundred terms is
far from 1.8e308), so that a plan that finishes always writes a finite JSON.
Integers that size the work (iterations, starts, edges, samples) have a maximum
that bounds the time and the memory of one plan.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass

import numpy as np

from dexqp.errors import InputError

#: where every limit is explained (named in each limit's error message)
DOC = "docs/limits.md"


def fmt(x: float) -> str:
    """A number as users read it in a message: ``0.05``, ``1e+300``, ``100`` (never
    ``np.float64(...)``)."""
    x = float(x)
    return f"{x:g}" if math.isfinite(x) else str(x)


def fmt_vector(v) -> str:
    """A vector as ``[0.1, 0, -1]`` (each component by :func:`fmt`)."""
    return "[" + ", ".join(fmt(x) for x in np.asarray(v, dtype=float).reshape(-1)) + "]"


def _is_number(value) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, (bool, np.bool_))


@dataclass(frozen=True)
class Limit:
    """A real number in ``[lo, hi]`` (``(lo, hi]`` when ``open_lo``), in ``unit``.

    Attributes:
        what: what the number is (``"a length"``), shown in the error message.
        lo, hi: the range; ``hi`` finite.
        unit: the unit shown after the range (``"m"``, ``"N"``, or ``""``).
        open_lo: the lower end is excluded (a radius > 0).
    """

    what: str
    lo: float
    hi: float
    unit: str = ""
    open_lo: bool = False

    def expected(self) -> str:
        left = "(" if self.open_lo else "["
        unit = f" {self.unit}" if self.unit else ""
        return f"{self.what} in {left}{fmt(self.lo)}, {fmt(self.hi)}]{unit} ({DOC})"

    def check(self, key: str, value) -> float:
        """``value`` as a float, or an :class:`InputError` naming ``key``."""
        if not _is_number(value):
            raise InputError(key, f"{self.what} (a number)", value)
        try:
            v = float(value)
        except OverflowError:  # an integer beyond the float range
            raise InputError(key, self.expected(), int(value)) from None
        if not math.isfinite(v) or v > self.hi or v < self.lo or (self.open_lo and v == self.lo):
            raise InputError(key, self.expected(), v)
        return v

    def vector(self, key: str, value, n: int) -> tuple[float, ...]:
        """A list (or array) of ``n`` numbers in range, each named ``key[i]``."""
        if isinstance(value, np.ndarray):
            value = value.reshape(-1).tolist() if value.ndim == 1 else value
        if not isinstance(value, (list, tuple)) or len(value) != n:
            raise InputError(key, f"a list of {n} numbers, each {self.expected()}", value)
        return tuple(self.check(f"{key}[{i}]", v) for i, v in enumerate(value))


@dataclass(frozen=True)
class IntLimit:
    """An integer in ``[lo, hi]`` that sizes work (iterations, edges, samples)."""

    what: str
    lo: int
    hi: int

    def expected(self) -> str:
        return f"{self.what}: an integer in [{self.lo}, {self.hi}] ({DOC})"

    def check(self, key: str, value) -> int:
        """``value`` as an int, or an :class:`InputError` naming ``key``."""
        if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Integral):
            raise InputError(key, self.expected(), value)
        v = int(value)
        if not self.lo <= v <= self.hi:
            raise InputError(key, self.expected(), v)
        return v


def text(key: str, value) -> str:
    """A non-empty string."""
    if not isinstance(value, str) or not value:
        raise InputError(key, "a non-empty string", value)
    return value


def flag(key: str, value) -> bool:
    """true or false."""
    if not isinstance(value, (bool, np.bool_)):
        raise InputError(key, "true or false", value)
    return bool(value)


def choice(key: str, value, options) -> str:
    """One of ``options`` (strings); a list or a table gets the same one-line error."""
    if not isinstance(value, str) or value not in options:
        raise InputError(key, f"one of {sorted(options)}", value)
    return value


def shorten(name: str, limit: int | None = None) -> str:
    """``name`` as echoed to the terminal: its first :data:`NAME_SHOWN_MAX` characters,
    then ``...`` when it is longer."""
    limit = NAME_SHOWN_MAX if limit is None else limit
    name = str(name).replace("\n", " ")
    return name if len(name) <= limit else name[:limit] + "..."


#: any other number of a task file (hand angles, weights, tolerances): finite, at most 10^6
NUMBER = Limit("a number", -1e6, 1e6)
#: any other count of a task file
COUNT_MAX = 10_000

# -- lengths and positions [m] ---------------------------------------------------------------

#: a length of the object (radius, height, radii, torque scale): 0.1 mm to 100 m
LENGTH = Limit("a length", 1e-4, 1e2, "m")
#: a coordinate of a point (centres, start points, centre of mass, palm): within 1 km
COORDINATE = Limit("a coordinate", -1e3, 1e3, "m")
#: a direction's component (axes, gravity direction, approach axis): any scale, finite
DIRECTION = Limit("a direction component", -1e6, 1e6)
#: gamma, the torsional friction of soft fingers [m] (a length, or 0 for hard contacts)
TORSIONAL_FRICTION = Limit("a torsional friction", 0.0, 1e2, "m")

# -- contact and task -------------------------------------------------------------------------

#: mu, the friction coefficient (physical values are below 2)
FRICTION = Limit("a friction coefficient", 0.0, 1e2, open_lo=True)
#: k, edges of the friction pyramid (the step QP, the metrics): the grasp metrics take the
#: convex hull of the n k wrenches in 6-D, measured at 1.3 s for 8 sites x 32 edges and
#: 15 s for 8 x 64; 32 edges approximate the cone within 0.5 % (1 - cos(pi / 32))
CONE_EDGES = IntLimit("cone edges", 3, 32)
#: a task threshold (Omega_R, Omega_T+-) [N per N of normal force]: no grasp of at most 8
#: unit contacts reaches more than 8 (1 + mu); 10^6 leaves room for any torque scale
THRESHOLD = Limit("a threshold", 0.0, 1e6, "N")
#: a threshold t = Omega_R + Omega_T as a result file records it
THRESHOLD_SUM = Limit("a threshold t", 0.0, 2e6, "N")
#: sites of one problem (the step QP has 2 n + 12 variables; the paper's hand has 4 fingers)
SITES_MAX = 8
#: a weight of a squared deficiency
WEIGHT = Limit("a weight", 0.0, 1e6)

# -- load and hand ----------------------------------------------------------------------------

#: the object's mass [kg]
MASS = Limit("a mass", 0.0, 1e5, "kg")
#: a force or torque component [N, N m] (load.task_wrench, hand.task_forces)
FORCE = Limit("a force", -1e6, 1e6, "N")
#: a fingertip's nominal normal force [N] (hand.contact_force)
CONTACT_FORCE = Limit("a contact force", 0.0, 1e6, "N", open_lo=True)
#: edges of the load's friction pyramid (load.cone = "pyramid"): n k force variables
LOAD_CONE_EDGES = IntLimit("load cone edges", 3, 256)
#: the load's cone margin, in [0, 1)
LOAD_MARGIN = Limit("a margin", 0.0, 0.999)

# -- the planner's work -----------------------------------------------------------------------

#: step QPs of one run
MAX_ITERATIONS = IntLimit("iterations", 1, 100_000)
#: extra start points (each is one more run)
MULTISTART = IntLimit("extra starts", 0, 1000)
#: start sets a guided plan tries (each is one more run)
CANDIDATES = IntLimit("candidates", 1, 1000)
#: N, the object model's sample points (memory ~ N k wrenches of 6 floats, per site count)
SAMPLE_POINTS = IntLimit("sample points", 1, 100_000)
#: the stop rule's window of accepted steps
STAGNATION_WINDOW = IntLimit("a window of steps", 1, 100_000)
#: the seed of the extra starts (numpy's generators take any integer; 2^63 - 1 keeps it int64)
SEED = IntLimit("a seed", 0, 2**63 - 1)
#: whole-plan runs per backend of ``dexqp compare --repeat``
COMPARE_REPEAT = IntLimit("repeats", 1, 100)
#: a planner length [rho] (trust region, stall step, start distance) or tolerance [N]
PLANNER_NUMBER = Limit("a planner setting", 0.0, 1e6)

# -- a manipulation's [motion] (dexqp.manipulation.motion) ------------------------------
#: a step of rotation per rule-2 event [deg]
STEP_DEG = Limit("a rotation step", 0.0, 90.0, "deg", open_lo=True)
#: a step of translation per rule-2 event [m]
STEP_M = Limit("a translation step", 0.0, 1.0, "m", open_lo=True)
#: a commanded rotation [deg] (ten turns either way)
ANGLE_DEG = Limit("a rotation angle", -3600.0, 3600.0, "deg")
#: a fraction (an envelope on the manipulability pi in [0, 1])
FRACTION = Limit("a fraction", 0.0, 1.0)
#: a joint-limit margin [rad]
JOINT_MARGIN = Limit("a joint margin", 0.0, 1.0, "rad")
#: how many events a manipulation may take
MAX_EVENTS = IntLimit("events", 1, 10_000)
#: palm poses the initial grasp of a manipulation plans and looks ahead from (0: off)
GRASP_CANDIDATES = IntLimit("palm poses", 0, 64)
#: rule-2 steps the initial grasp is looked ahead over (0: every step of the motion)
GRASP_LOOKAHEAD = IntLimit("look-ahead steps", 0, 10_000)

# -- files and messages -----------------------------------------------------------------------

#: largest task or result file read [bytes]
TEXT_FILE_MAX = 128 * 2**20
#: deepest nesting of lists and tables in a task or result file (a task needs 3)
NESTING_MAX = 32
#: characters of a name echoed to the terminal (the JSON keeps the whole name)
NAME_SHOWN_MAX = 80
#: a result's normals and tangents must be orthonormal within this
FRAME_TOLERANCE = 1e-6
#: a result's site on an analytic object must lie within this fraction of its length
#: scale of the surface (results are written with full double precision: 1e-9 in practice)
SITE_SURFACE_TOLERANCE = 1e-6
#: ... and its normal must be the surface's: n . n_surface >= 1 - this (0.08 degrees)
NORMAL_TOLERANCE = 1e-6
#: ``dexqp metrics`` warns about a site farther than this many rho from the centre of mass
#: (with the default torque scale no surface point is farther than 1 rho)
SITE_DISTANCE_WARN = 1.5
#: ``dexqp metrics`` warns when every site is within this many rho of the centre of mass
SITE_CENTRE_WARN = 1e-2


def finite_json(data):
    """``data`` (a JSON-like tree of dicts, lists and numbers) with every NaN and infinity
    replaced by ``None`` (JSON ``null``); when any was replaced and ``data`` is a dict, the
    JSON paths of the replaced values (``"metrics.closure_distance"``, ``"history[3].objective"``)
    and what they were are listed under the key ``non_finite``: ``{path: "inf"}``. A tree
    without any is returned as it is (no copy)."""
    found: dict[str, str] = {}

    def walk(value, path: str):
        if isinstance(value, float | np.floating):
            if math.isfinite(value):
                return value
            found[path or "$"] = str(float(value))
            return None
        if isinstance(value, dict):
            return {k: walk(v, f"{path}.{k}" if path else str(k)) for k, v in value.items()}
        if isinstance(value, list | tuple):
            return [walk(v, f"{path}[{i}]") for i, v in enumerate(value)]
        return value

    out = walk(data, "")
    if not found:
        return data
    if isinstance(out, dict):
        out["non_finite"] = found
    return out
