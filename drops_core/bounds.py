"""The bounds every numeric input of drops is checked against: scene files, params, importers and the viewer.

Each bound follows from the physics of a capture, never from the demo, and its reason is written beside it (and in
docs/scene-format.md): a value outside one is a corrupt file, a unit or typing mistake, or a hostile input — not a
real capture. The bounds are deliberately loose (mm- or km-scale scenes, telephoto and fisheye lenses, 4K / 8K
images, high frame rates all pass); their job is to refuse what would crash, hang or exhaust memory later.

:class:`Range` is the one bound type: the scene validator, the param layer (``Annotated[int, Range(1, ...)]`` on a
``Params`` field), the importers and the viewer all call :meth:`Range.problem` or :func:`check_number`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Annotated

from drops_core.errors import InputError

# -- time ---------------------------------------------------------------------------------------------------------
# Frames: 100 000 is 55 minutes at 30 fps or 100 s at 1000 fps; the stages hold per-frame state (poses, tracks,
# trajectories) in memory, so a longer clip is split, not loaded.
MAX_NUM_FRAMES = 100_000
# fps is the clip's time base (the viewer's playback rate, the exported videos' rate). 1000 covers every video and
# industrial camera mode; a high-speed capture is stored at its playback rate. The lower end: one frame per 1000 s
# (a time-lapse) — below it the viewer would wait over 16 minutes between frames.
MIN_FPS = 1e-3
MAX_FPS = 1000.0

# -- images and cameras -------------------------------------------------------------------------------------------
# 16384 px per side is above every single sensor (the largest stills are ~14 000 px wide; 8K video is 7680).
MAX_IMAGE_SIDE = 16_384
# One row per image: a million images is far beyond any capture (and its table alone is ~100 MB).
MAX_CAMERA_ROWS = 1_000_000
# Focal length relative to the longer image side, f / max(W, H) = 1 / (2 tan(fov / 2)): 0.01 is a 177° field of view
# (a pinhole cannot reach 180°; fisheyes are undistorted before import), 1000 is 0.06° (a 2000 mm lens on a full
# frame sensor has f / W ≈ 56). Outside: a focal length in mm or metres instead of pixels, or garbage.
MIN_FOCAL_RATIO = 0.01
MAX_FOCAL_RATIO = 1000.0
# The principal point lies within this many image sizes of the image centre. Off-centre principal points come from
# crops: a point 100 sizes away would make the image a 1/200 crop of its sensor's width. Further out: a unit mistake
# (normalised or mm coordinates) or garbage.
MAX_PRINCIPAL_OFFSET = 100.0

# -- space --------------------------------------------------------------------------------------------------------
# |coordinate| in scene units (metres): a million is 1000 km in metres, or 1 km when a tool writes millimetres.
# The rasteriser and the fit use float32, whose spacing at 1e6 is 0.06, so nothing beyond could be rendered anyway.
MAX_COORDINATE = 1e6
# A metres-per-unit scale factor (scene.json generator.scale): micrometres to kilometres per unit.
MIN_SCALE, MAX_SCALE = 1e-6, 1e6
# Ground-truth tracks: 10 million (track, frame) rows (~10 000 points over 1000 frames) — evaluation needs a few
# thousand points; the table is held as [T, K, 3] float64 (24 bytes per cell).
MAX_GT_TRACK_ROWS = 10_000_000
MAX_GT_TRACK_CELLS = 50_000_000  # num_frames × distinct tracks: 1.2 GB as [T, K, 3] float64

# -- params -------------------------------------------------------------------------------------------------------
# Optimisation steps: the paper's longest schedule is 30 000; ten million steps would run for weeks on a GPU.
MAX_ITERATIONS = 10_000_000
# Things counted (Gaussians, points, queries, features, neighbours, pixels): 100 million is ~10 GB of Gaussians.
MAX_COUNT = 100_000_000
# Threads: far above any machine's cores (0 = the library's default).
MAX_THREADS = 4096
# Learning rates, weights and other scalars: finite and within ±1e6 (no loss or step size of this pipeline is
# anywhere near; a larger one is a typo that diverges the fit at its first step).
MAX_SCALAR = 1e6


@dataclass(frozen=True)
class Range:
    """A closed (or, with ``lo_open``, half-open) interval ``[lo, hi]`` for a number; ``None`` = unbounded on that
    side. ``integer`` also requires an int. NaN and inf are always refused. ``why`` is the reason shown in errors."""

    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    integer: bool = False
    why: str = ""

    def describe(self) -> str:
        """The interval in words, e.g. 'an integer in 1..10000000' or 'a finite number > 0 and <= 1000'."""
        kind = "an integer" if self.integer else "a finite number"
        lo = None if self.lo is None else f"{'>' if self.lo_open else '>='} {_fmt(self.lo)}"
        hi = None if self.hi is None else f"<= {_fmt(self.hi)}"
        if self.integer and lo and hi and not self.lo_open:
            return f"{kind} in {_fmt(self.lo)}..{_fmt(self.hi)}"
        return " and ".join([f"{kind} {lo}" if lo else kind] + ([hi] if hi else []))

    def problem(self, value) -> str | None:
        """None when ``value`` fits, else why not ('is nan, expected a finite number > 0')."""
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            return f"is {value!r}, expected {self.describe()}"
        if self.integer and not isinstance(value, int):
            return f"is {value!r}, expected {self.describe()}"
        if not math.isfinite(value):
            return f"is {value!r}, expected {self.describe()} (NaN and inf are refused)"
        low = self.lo is not None and (value <= self.lo if self.lo_open else value < self.lo)
        if low or (self.hi is not None and value > self.hi):
            why = f"; {self.why}" if self.why else ""
            return f"is {value!r}, expected {self.describe()}{why}"
        return None


def _fmt(x: float) -> str:
    """A bound as written in messages: integers in full (10000000), other numbers in %g."""
    return str(int(x)) if float(x).is_integer() and abs(x) < 1e15 else f"{x:g}"


# The bounds shared by several inputs.
FPS = Range(MIN_FPS, MAX_FPS, why="frames per second (store a high-speed capture at its playback rate)")
NUM_FRAMES = Range(1, MAX_NUM_FRAMES, integer=True, why="frames of one clip (split a longer one)")
IMAGE_SIDE = Range(1, MAX_IMAGE_SIDE, integer=True, why=f"pixels, at most {MAX_IMAGE_SIDE}")
COORDINATE = Range(-MAX_COORDINATE, MAX_COORDINATE, why="scene units (metres)")
SCALE = Range(MIN_SCALE, MAX_SCALE, why="metres per unit")
FINITE = Range()
ITERATIONS = Range(1, MAX_ITERATIONS, integer=True)
STEPS = Range(0, MAX_ITERATIONS, integer=True)  # 0 = none / off
COUNT = Range(0, MAX_COUNT, integer=True)
POSITIVE_COUNT = Range(1, MAX_COUNT, integer=True)
THREADS = Range(0, MAX_THREADS, integer=True)  # 0 = the library's default
SEED = Range(0, 2**32 - 1, integer=True)  # numpy's and torch's seeds are unsigned 32 / 64 bit
RATE = Range(0, MAX_SCALAR)  # learning rates, weights, scales: >= 0 (0 disables)
POSITIVE = Range(0, MAX_SCALAR, lo_open=True)
FRACTION = Range(0, 1)
SCALAR = Range(-MAX_SCALAR, MAX_SCALAR)
UNIT_INTERVAL = Range(0, 1, lo_open=True)  # (0, 1]
# A pixel coordinate (a box corner): within one image size outside the largest image.
PIXEL_COORDINATE = Range(-MAX_IMAGE_SIDE, 2 * MAX_IMAGE_SIDE, why="pixels")


def check_number(value, rng: Range, where: str, fix: str = "") -> float | int:
    """``value`` if it fits ``rng``, else InputError '<where> is <value>, expected …[; fix]' (one line)."""
    problem = rng.problem(value)
    if problem is not None:
        raise InputError(f"{where} {problem}" + (f"; {fix}" if fix else ""))
    return value


def to_number(value, rng: Range, where: str, fix: str = "") -> float | int:
    """Like :func:`check_number` for a value read from a text format (JSON / YAML): a numeric string such as "30"
    is not accepted — a number is a number — but an integral float (``60.0``) is accepted where ``rng`` wants an
    integer."""
    if rng.integer and isinstance(value, float) and value.is_integer() and abs(value) <= 2**53:
        value = int(value)
    return check_number(value, rng, where, fix)


def focal_problem(f, width: int, height: int) -> str | None:
    """None when the focal length ``f`` (pixels) is a physical one for a ``width`` × ``height`` image (see
    :data:`MIN_FOCAL_RATIO`), else why not."""
    side = max(width, height)
    rng = Range(MIN_FOCAL_RATIO * side, MAX_FOCAL_RATIO * side)
    problem = rng.problem(f)
    if problem is None:
        return None
    return (
        f"{problem} ({MIN_FOCAL_RATIO:g} to {MAX_FOCAL_RATIO:g} × the image's longer side {side}: a field of view "
        "between 0.06° and 177°; a focal length in mm must be converted to pixels)"
    )


def principal_point_problem(c, size: int, longer_side: int) -> str | None:
    """None when the principal point coordinate ``c`` lies within :data:`MAX_PRINCIPAL_OFFSET` image sizes of the
    centre ``(size − 1) / 2`` of its axis (``size`` pixels; ``longer_side`` sets the allowed distance), else why."""
    centre, reach = (size - 1) / 2.0, MAX_PRINCIPAL_OFFSET * longer_side
    rng = Range(centre - reach, centre + reach)
    problem = rng.problem(c)
    if problem is None:
        return None
    return f"{problem} (within {MAX_PRINCIPAL_OFFSET:g} image sizes of the image centre {centre:g}; pixels, not mm)"


# Field types of the stages' Params (drops_core/params/): the type and its bound in one name, e.g.
# ``iterations: Iterations  # meaning``. A bound of its own: ``Annotated[int, Range(1, 16, integer=True)]``.
Iterations = Annotated[int, ITERATIONS]  # optimisation steps, >= 1
Steps = Annotated[int, STEPS]  # steps or a period in steps, >= 0 (0: none / off)
Count = Annotated[int, COUNT]  # a number of things, >= 0
PositiveCount = Annotated[int, POSITIVE_COUNT]  # a number of things, >= 1
Threads = Annotated[int, THREADS]
Seed = Annotated[int, SEED]
Rate = Annotated[float, RATE]  # a learning rate, weight or tolerance, >= 0
Positive = Annotated[float, POSITIVE]  # a length, scale or factor, > 0
Fraction = Annotated[float, FRACTION]  # in [0, 1]
Fps = Annotated[float, FPS]
Scale = Annotated[float, SCALE]
Pixels = Annotated[int, IMAGE_SIDE]
Frames = Annotated[int, NUM_FRAMES]
UnitInterval = Annotated[float, UNIT_INTERVAL]  # in (0, 1]
PixelCoordinate = Annotated[float, PIXEL_COORDINATE]
