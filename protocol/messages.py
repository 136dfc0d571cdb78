"""Message types of the keyhole wire protocol (see ``protocol/SPEC.md``, the authority).

A message is a multipart ZeroMQ message. Frame 0 is a msgpack map, the header, with at least
``type`` and ``v``; an ``arrays`` entry lists ``[name, dtype, shape]`` for every following
frame, which is the raw little-endian buffer of that array. Binary STL travels as a ``|u1``
array named ``stl``. Nothing is pickled and no floats travel as msgpack lists.

Decoding is strict where it matters and tolerant where the spec says so: unknown extra header
fields are ignored, but a missing or mistyped field, a frame whose length disagrees with its
declared shape, a dtype outside the allowed set, non-finite numbers, or a different major
version raise :class:`ProtocolError` (or a subclass) with a message that names the field.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any, ClassVar

import msgpack
import numpy as np

from .errors import LimitError, ProtocolError, VersionError
from .stl import MAX_TRIANGLES, TRIANGLE_BYTES, decode_stl, stl_triangle_count

PROTOCOL_VERSION = "1.0"
PROTOCOL_MAJOR = int(PROTOCOL_VERSION.split(".")[0])

#: Application limit on a whole message (all frames). Above it the peer answers ``error``.
MAX_MESSAGE_BYTES = 64 * 1024 * 1024
#: Hard cap set as ZMQ_MAXMSGSIZE on every socket; libzmq drops the connection above it.
HARD_CAP_BYTES = 2 * MAX_MESSAGE_BYTES
#: Limit on the msgpack header frame.
MAX_HEADER_BYTES = 1024 * 1024
#: Limits the msgpack parser enforces while it reads a header (before any Python code walks
#: it): one string or bin value, one array, one map.
MAX_STRING_BYTES = 64 * 1024
MAX_ARRAY_LEN = 100_000
MAX_MAP_LEN = 10_000
#: Deepest nesting of maps and lists in a header (the header map itself is level 1). The
#: parser alone allows ~1024 levels, deep enough to overflow a recursive walk; this limit is
#: checked by an iterative walk before any other check looks at a value.
MAX_DEPTH = 16
#: Most values (scalars, maps and lists, each counted once) in one header.
MAX_HEADER_ITEMS = 100_000

ALLOWED_DTYPES = {"<f4", "<f8", "<i4", "<i8", "<u4", "|u1", "<i2", "|i1"}

if tuple(int(p) for p in msgpack.version[:3]) < (1, 2, 1):  # pragma: no cover
    raise ImportError("keyhole's protocol needs msgpack >= 1.2.1 (older Unpackers can crash)")


def _major(v: str) -> int:
    try:
        return int(str(v).split(".")[0])
    except ValueError:
        raise ProtocolError(f"protocol version {v!r} is not of the form MAJOR.MINOR") from None


def check_version(v: str) -> None:
    """Raise VersionError unless ``v`` has our major version."""
    if _major(v) != PROTOCOL_MAJOR:
        raise VersionError(
            f"protocol version mismatch: peer speaks {v}, this side speaks {PROTOCOL_VERSION}"
        )


# --------------------------------------------------------------------------------------------
# schema description
# --------------------------------------------------------------------------------------------

_FLOAT = (float, int)


@dataclass(frozen=True)
class _Arr:
    """An array field: allowed dtypes, dimensionality, and whether it must be finite."""

    dtypes: tuple[str, ...]
    ndim: int
    finite: bool = True
    nonnegative: bool = False


class Message:
    """Base of all message dataclasses."""

    TYPE: ClassVar[str] = ""
    HEADER: ClassVar[dict[str, tuple]] = {}  # name -> accepted python types
    #: header fields that may be left out (an extension of the message); absent = None
    OPTIONAL: ClassVar[dict[str, tuple]] = {}
    ARRAYS: ClassVar[dict[str, _Arr]] = {}

    def header_fields(self) -> dict[str, Any]:
        return {k: getattr(self, k) for k in self.HEADER}


def _path(node) -> str:
    """The dotted path of a node of :func:`check_header_shape`'s walk (built only on error)."""
    parts = []
    while node is not None:
        node, key = node
        parts.append(f"[{key}]" if isinstance(key, int) else f".{str(key)[:40]}")
    return "".join(reversed(parts)).lstrip(".")


def check_header_shape(name: str, value: Any) -> None:
    """Bound a header value's nesting and size, iteratively (never recursion).

    Raises LimitError (``over_limit``) naming the path of the first map or list deeper than
    :data:`MAX_DEPTH` levels (``value`` itself is level 1) or when ``value`` holds more than
    :data:`MAX_HEADER_ITEMS` values. Paths are kept as parent links and only spelled out for
    the message, so a long key deep down costs nothing per node.
    """
    stack: list = [(value, 1, (None, name))]
    count = 0
    while stack:
        v, depth, node = stack.pop()
        count += 1
        if count > MAX_HEADER_ITEMS:
            raise LimitError(f"{name} holds more than {MAX_HEADER_ITEMS} values")
        if isinstance(v, (dict, list, tuple)):
            if depth > MAX_DEPTH:
                raise LimitError(f"field {_path(node)!r:.200} nests deeper than {MAX_DEPTH} levels")
            items = v.items() if isinstance(v, dict) else enumerate(v)
            stack.extend((x, depth + 1, (node, k)) for k, x in items)


def _check_finite_value(name: str, value: Any) -> None:
    """Raise ProtocolError ``non_finite`` for a NaN or Inf anywhere in ``value`` (iterative;
    call :func:`check_header_shape` first, which bounds the walk)."""
    stack: list = [(value, (None, name))]
    while stack:
        v, node = stack.pop()
        if isinstance(v, float):
            if not math.isfinite(v):
                raise ProtocolError(f"field {_path(node)!r} is not finite ({v})", code="non_finite")
        elif isinstance(v, dict):
            stack.extend((x, (node, k)) for k, x in v.items())
        elif isinstance(v, (list, tuple)):
            stack.extend((x, (node, i)) for i, x in enumerate(v))


@dataclass(frozen=True, eq=False)
class Hello(Message):
    """Client → server: who I am. ``capabilities`` is a free map (engines, max rays, …)."""

    TYPE: ClassVar[str] = "hello"
    HEADER: ClassVar[dict] = {"role": (str,), "name": (str,), "capabilities": (dict,)}
    role: str = "raytracer"
    name: str = ""
    capabilities: dict = field(default_factory=dict)
    v: str = PROTOCOL_VERSION


@dataclass(frozen=True, eq=False)
class Welcome(Message):
    """Server → client: session accepted, with the scene's optics and beam/tracer settings.

    ``optics`` is ``{"kind": "table"}`` with the arrays ``optics_T``, ``optics_n``,
    ``optics_k`` (K, -, -), or ``{"kind": "constant", "absorptivity": A}``.
    """

    TYPE: ClassVar[str] = "welcome"
    HEADER: ClassVar[dict] = {
        "session_id": (str,),
        "scene": (str,),
        "material": (str,),
        "optics": (dict,),
        "beam": (dict,),
        "tracer": (dict,),
    }
    ARRAYS: ClassVar[dict] = {
        "optics_T": _Arr(("<f8",), 1, nonnegative=True),
        "optics_n": _Arr(("<f8",), 1),
        "optics_k": _Arr(("<f8",), 1),
    }
    session_id: str = ""
    scene: str = ""
    material: str = ""
    optics: dict = field(default_factory=dict)
    beam: dict = field(default_factory=dict)
    tracer: dict = field(default_factory=dict)
    optics_T: np.ndarray | None = None
    optics_n: np.ndarray | None = None
    optics_k: np.ndarray | None = None
    v: str = PROTOCOL_VERSION


@dataclass(frozen=True, eq=False)
class Surface(Message):
    """Server → client: the surface to trace at exchange ``step``.

    stl : binary STL bytes (n triangles). temperature : (n,) float32, K.
    beam : {"position": [x, y, z] m, "direction": [dx, dy, dz], "power_W", "spot_diameter_m",
    "velocity": [vx, vy, vz] m/s}.
    share : optional ``{"index": i, "count": S}`` (:class:`RayShare`): trace only share i of
    the S shares of the surface's rays. Absent (None): trace all rays, as a single client does.
    """

    TYPE: ClassVar[str] = "surface"
    HEADER: ClassVar[dict] = {
        "session_id": (str,),
        "step": (int,),
        "t": _FLOAT,
        "beam": (dict,),
    }
    OPTIONAL: ClassVar[dict] = {"share": (dict,)}
    ARRAYS: ClassVar[dict] = {
        "stl": _Arr(("|u1",), 1, finite=False),
        "temperature": _Arr(("<f4",), 1, nonnegative=True),
    }
    session_id: str = ""
    step: int = 0
    t: float = 0.0
    beam: dict = field(default_factory=dict)
    stl: bytes = b""
    temperature: np.ndarray | None = None
    share: dict | None = None
    v: str = PROTOCOL_VERSION

    @property
    def beam_state(self) -> "BeamState":
        """``beam`` typed and checked (ProtocolError naming the field; see :class:`BeamState`)."""
        return BeamState.from_header(self.beam, "surface.beam")

    @property
    def ray_share(self) -> "RayShare | None":
        """``share`` typed and checked (None: all rays; ProtocolError naming the field)."""
        return None if self.share is None else RayShare.from_header(self.share, "surface.share")


@dataclass(frozen=True, eq=False)
class Intensity(Message):
    """Client → server: absorbed intensity per triangle (W/m²) and the power book.

    Without ``share``, ``intensity`` is float32 and the book covers all rays of the surface.
    With ``share`` (the surface's, echoed), it is float64 — the server sums the shares before
    it rounds — and ``incident_W`` … ``n_rays`` cover that share's rays only.
    """

    TYPE: ClassVar[str] = "intensity"
    HEADER: ClassVar[dict] = {
        "session_id": (str,),
        "step": (int,),
        "incident_W": _FLOAT,
        "absorbed_W": _FLOAT,
        "escaped_W": _FLOAT,
        "lost_W": _FLOAT,
        "n_rays": (int,),
        "trace_s": _FLOAT,
    }
    OPTIONAL: ClassVar[dict] = {"share": (dict,)}
    ARRAYS: ClassVar[dict] = {"intensity": _Arr(("<f4", "<f8"), 1, nonnegative=True)}
    session_id: str = ""
    step: int = 0
    incident_W: float = 0.0
    absorbed_W: float = 0.0
    escaped_W: float = 0.0
    lost_W: float = 0.0
    n_rays: int = 0
    trace_s: float = 0.0
    intensity: np.ndarray | None = None
    share: dict | None = None
    v: str = PROTOCOL_VERSION

    @property
    def ray_share(self) -> "RayShare | None":
        """``share`` typed and checked (None: all rays; ProtocolError naming the field)."""
        return None if self.share is None else RayShare.from_header(self.share, "intensity.share")


@dataclass(frozen=True, eq=False)
class Error(Message):
    """Either side: the message it answers was refused. The sender keeps running."""

    TYPE: ClassVar[str] = "error"
    HEADER: ClassVar[dict] = {"code": (str,), "message": (str,)}
    code: str = "error"
    message: str = ""
    v: str = PROTOCOL_VERSION


@dataclass(frozen=True, eq=False)
class Bye(Message):
    """Server → client: the run is over. ``summary`` is a small map (steps, energy book)."""

    TYPE: ClassVar[str] = "bye"
    HEADER: ClassVar[dict] = {"summary": (dict,)}
    summary: dict = field(default_factory=dict)
    v: str = PROTOCOL_VERSION


@dataclass(frozen=True, eq=False)
class Heartbeat(Message):
    """Either side, every heartbeat interval: I am alive (``busy`` while computing)."""

    TYPE: ClassVar[str] = "heartbeat"
    HEADER: ClassVar[dict] = {"busy": (bool,)}
    busy: bool = False
    v: str = PROTOCOL_VERSION


# --------------------------------------------------------------------------------------------
# the typed content of header maps: beam state, tracer and optics settings
# --------------------------------------------------------------------------------------------

#: Vocabulary of the maps below (SPEC, "Messages").
PROFILES = ("gaussian", "tophat")
REFLECTIONS = ("specular", "lambert")
SAMPLINGS = ("random", "sobol")
POLARISATIONS = ("unpolarised", "circular", "s", "p")
OPTICS_KINDS = ("table", "constant")
#: Most rays a welcome may ask for (the tracer holds ~100 bytes a ray at once).
MAX_RAYS = 100_000_000
#: Most shares the rays of one surface may be split into (``surface.share.count``).
MAX_SHARES = 4096


def _is_number(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _number(where: str, value, *, low=None, low_open=False, high=None, unit="") -> float:
    """A finite number in [low, high] (``low_open``: (low, high]), else ProtocolError naming
    ``where``: ``bad_field`` for the type or range, ``non_finite`` for NaN/Inf."""
    if not _is_number(value):
        raise ProtocolError(f"{where} must be a number, got {type(value).__name__} {value!r:.40}",
                            code="bad_field")
    x = float(value)
    if not math.isfinite(x):
        raise ProtocolError(f"{where} is not finite ({x})", code="non_finite")
    if low is not None and (x <= low if low_open else x < low):
        raise ProtocolError(f"{where} must be {'>' if low_open else '>='} {low}{unit}, got {value!r}",
                            code="bad_field")
    if high is not None and x > high:
        raise ProtocolError(f"{where} must be <= {high}{unit}, got {value!r}", code="bad_field")
    return x


def _integer(where: str, value, *, low: int, high: int | None = None) -> int:
    if not isinstance(value, int) or isinstance(value, bool):
        raise ProtocolError(f"{where} must be an integer, got {type(value).__name__} {value!r:.40}",
                            code="bad_field")
    if value < low or (high is not None and value > high):
        bounds = f">= {low}" if high is None else f"in [{low}, {high}]"
        raise ProtocolError(f"{where} must be {bounds}, got {value}", code="bad_field")
    return value


def _vector3(where: str, value) -> tuple[float, float, float]:
    if not (isinstance(value, (list, tuple)) and len(value) == 3):
        raise ProtocolError(f"{where} must be a list of 3 numbers, got {value!r:.60}", code="bad_field")
    return tuple(_number(f"{where}[{i}]", c) for i, c in enumerate(value))


def _choice(where: str, value, choices: tuple[str, ...]) -> str:
    if not isinstance(value, str) or value not in choices:
        raise ProtocolError(f"{where} must be one of {', '.join(choices)}; got {value!r:.40}",
                            code="bad_field")
    return value


def _require(where: str, header: dict, key: str):
    if key not in header:
        raise ProtocolError(f"{where} lacks field {key!r} ({where}.{key})", code="missing_field")
    return header[key]


@dataclass(frozen=True)
class BeamState:
    """The laser beam of one surface: ``surface.beam`` on the wire, typed and checked.

    position : (3,) m, a point on the beam axis. direction : (3,), not zero (unit after the
    tracer normalises it). power_W : W, >= 0. spot_diameter_m : m, > 0 (gaussian: 2w, w the
    1/e² radius; tophat: the disk's diameter; focused: at the waist). velocity : (3,) m/s.
    Optional: profile (None: the session's, ``welcome.beam.profile``, else gaussian), waist_z
    (m; None: collimated), m2 (>= 1, default 1), wavelength_m (m, > 0, default 1.064e-6).
    The five required fields have no default: a missing one is ``missing_field``.
    """

    position: tuple[float, float, float]
    direction: tuple[float, float, float]
    power_W: float
    spot_diameter_m: float
    velocity: tuple[float, float, float]
    profile: str | None = None
    waist_z: float | None = None
    m2: float = 1.0
    wavelength_m: float = 1.064e-6

    REQUIRED: ClassVar[tuple[str, ...]] = ("position", "direction", "power_W", "spot_diameter_m",
                                           "velocity")

    def __post_init__(self):
        # built in Python: the same checks as from_header, and the same normalised values
        h = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        h = {k: v.item() if isinstance(v, np.generic) else v for k, v in h.items()}
        for key in ("position", "direction", "velocity"):
            h[key] = list(np.asarray(h[key], dtype=np.float64).ravel()) if h[key] is not None else None
        checked = BeamState.from_header(h, "beam")
        for f in dataclasses.fields(self):
            object.__setattr__(self, f.name, getattr(checked, f.name))

    @classmethod
    def from_header(cls, beam, where: str = "surface.beam") -> "BeamState":
        """Check a beam map; raise ProtocolError naming ``where.field`` on anything wrong.
        Unknown extra keys are ignored, as everywhere in the protocol."""
        if not isinstance(beam, dict):
            raise ProtocolError(f"{where} must be a map, got {type(beam).__name__}", code="bad_field")
        req = {k: _require(where, beam, k) for k in cls.REQUIRED}
        direction = _vector3(f"{where}.direction", req["direction"])
        if not any(direction):
            raise ProtocolError(f"{where}.direction must not be the zero vector", code="bad_field")
        profile = beam.get("profile")
        waist_z = beam.get("waist_z")
        state = object.__new__(cls)
        for name, value in (
            ("position", _vector3(f"{where}.position", req["position"])),
            ("direction", direction),
            ("power_W", _number(f"{where}.power_W", req["power_W"], low=0.0, unit=" W")),
            ("spot_diameter_m", _number(f"{where}.spot_diameter_m", req["spot_diameter_m"],
                                        low=0.0, low_open=True, unit=" m")),
            ("velocity", _vector3(f"{where}.velocity", req["velocity"])),
            ("profile", None if profile is None else _choice(f"{where}.profile", profile, PROFILES)),
            ("waist_z", None if waist_z is None else _number(f"{where}.waist_z", waist_z)),
            ("m2", _number(f"{where}.m2", beam.get("m2", 1.0), low=1.0)),
            ("wavelength_m", _number(f"{where}.wavelength_m", beam.get("wavelength_m", 1.064e-6),
                                     low=0.0, low_open=True, unit=" m")),
        ):
            object.__setattr__(state, name, value)
        return state

    def to_header(self) -> dict:
        """The wire map (lists for vectors; optional fields only when set)."""
        h = {"position": list(self.position), "direction": list(self.direction),
             "power_W": self.power_W, "spot_diameter_m": self.spot_diameter_m,
             "velocity": list(self.velocity), "m2": self.m2, "wavelength_m": self.wavelength_m}
        if self.profile is not None:
            h["profile"] = self.profile
        if self.waist_z is not None:
            h["waist_z"] = self.waist_z
        return h


@dataclass(frozen=True)
class RayShare:
    """Share ``index`` of the ``count`` shares of one surface's rays (``surface.share``).

    The N rays of a surface (``welcome.tracer.n_rays``) are numbered 0 … N−1 in the order
    the tracer draws them from the surface's seed; share i of S holds the rays
    [⌊iN/S⌋, ⌊(i+1)N/S⌋) (:meth:`ray_range`), each carrying P/N as in a trace of all N. The
    S shares partition the rays, so the server's sum of their tallies, in share order, is a
    function of (surface, seed, N, S) alone — whichever client traced which share.
    ``index`` in [0, count), ``count`` in [1, :data:`MAX_SHARES`] (and <= N, checked by the
    tracer, which knows N).
    """

    index: int
    count: int

    def __post_init__(self):
        RayShare.from_header({"index": self.index, "count": self.count}, "share")

    @classmethod
    def from_header(cls, share, where: str = "surface.share") -> "RayShare":
        """Check a share map; raise ProtocolError naming ``where.field`` on anything wrong."""
        if not isinstance(share, dict):
            raise ProtocolError(f"{where} must be a map, got {type(share).__name__}", code="bad_field")
        count = _integer(f"{where}.count", _require(where, share, "count"), low=1, high=MAX_SHARES)
        index = _integer(f"{where}.index", _require(where, share, "index"), low=0, high=count - 1)
        state = object.__new__(cls)
        object.__setattr__(state, "index", index)
        object.__setattr__(state, "count", count)
        return state

    def to_header(self) -> dict:
        return {"index": self.index, "count": self.count}

    def ray_range(self, n_rays: int) -> tuple[int, int]:
        """The rays [start, stop) of this share among ``n_rays``: ⌊iN/S⌋, ⌊(i+1)N/S⌋.

        Raises ProtocolError (``bad_field``) when there are fewer rays than shares (a share
        would be empty)."""
        n = int(n_rays)
        if self.count > n:
            raise ProtocolError(f"surface.share.count {self.count} is more than the {n} rays of "
                                "the surface (welcome.tracer.n_rays): a share would be empty",
                                code="bad_field")
        return self.index * n // self.count, (self.index + 1) * n // self.count


def check_tracer_settings(tracer: dict, where: str = "welcome.tracer") -> None:
    """Types and ranges of the optional keys of ``welcome.tracer`` (SPEC): n_rays in
    [1, MAX_RAYS], max_reflections >= 0, seed >= 0 (integers), reflection, sampling."""
    if "n_rays" in tracer:
        _integer(f"{where}.n_rays", tracer["n_rays"], low=1, high=MAX_RAYS)
    if "max_reflections" in tracer:
        _integer(f"{where}.max_reflections", tracer["max_reflections"], low=0)
    if "seed" in tracer:
        _integer(f"{where}.seed", tracer["seed"], low=0, high=2**64 - 1)
    if "reflection" in tracer:
        _choice(f"{where}.reflection", tracer["reflection"], REFLECTIONS)
    if "sampling" in tracer:
        _choice(f"{where}.sampling", tracer["sampling"], SAMPLINGS)


def check_optics_settings(w: "Welcome", where: str = "welcome.optics") -> None:
    """``welcome.optics``: a constant absorptivity in [0, 1], or a table (named, or the three
    arrays of equal length with strictly increasing T)."""
    kind = _choice(f"{where}.kind", w.optics.get("kind", "table"), OPTICS_KINDS)
    if kind == "constant":
        _number(f"{where}.absorptivity", _require(where, w.optics, "absorptivity"), low=0.0, high=1.0)
        return
    if "name" in w.optics and not isinstance(w.optics["name"], str):
        raise ProtocolError(f"{where}.name must be a string", code="bad_field")
    if "polarisation" in w.optics:
        _choice(f"{where}.polarisation", w.optics["polarisation"], POLARISATIONS)
    cols = {"optics_T": w.optics_T, "optics_n": w.optics_n, "optics_k": w.optics_k}
    given = [k for k, a in cols.items() if a is not None]
    if given and len(given) != 3:
        missing = sorted(set(cols) - set(given))
        raise ProtocolError(f"welcome has {', '.join(given)} but lacks {', '.join(missing)}",
                            code="missing_field")
    if given:
        sizes = {a.shape[0] for a in cols.values()}
        if len(sizes) != 1 or 0 in sizes:
            raise ProtocolError(f"welcome optics arrays need equal, non-zero lengths, got "
                                f"{[a.shape[0] for a in cols.values()]}", code="bad_length")
        if np.any(np.diff(w.optics_T) <= 0.0):
            raise ProtocolError("welcome.optics_T must be strictly increasing", code="bad_field")


MESSAGE_TYPES: dict[str, type[Message]] = {
    cls.TYPE: cls for cls in (Hello, Welcome, Surface, Intensity, Error, Bye, Heartbeat)
}


# --------------------------------------------------------------------------------------------
# encode
# --------------------------------------------------------------------------------------------


def _as_wire_array(name: str, spec: _Arr, value) -> np.ndarray:
    if isinstance(value, (bytes, bytearray, memoryview)):
        arr = np.frombuffer(value, dtype=np.uint8)
    else:
        arr = np.asarray(value)
        if arr.dtype.str not in spec.dtypes:
            arr = arr.astype(spec.dtypes[0])
    if arr.ndim != spec.ndim:
        raise ProtocolError(f"array {name!r} must have {spec.ndim} dimension(s), got {arr.ndim}")
    return np.ascontiguousarray(arr)


def encode(msg: Message) -> list[bytes | memoryview]:
    """Encode a message into ZeroMQ frames: [msgpack header, array buffers...]."""
    header: dict[str, Any] = {"type": msg.TYPE, "v": msg.v}
    if isinstance(msg, Surface):  # never send a beam the receiver must refuse
        BeamState.from_header(msg.beam, "surface.beam")
    for name in msg.HEADER:
        value = getattr(msg, name)
        check_header_shape(f"{msg.TYPE}.{name}", value)
        _check_finite_value(f"{msg.TYPE}.{name}", value)
        header[name] = value
    for name in msg.OPTIONAL:
        value = getattr(msg, name)
        if value is None:
            continue  # absent: the message as a peer without the extension sends it
        check_header_shape(f"{msg.TYPE}.{name}", value)
        if name == "share":
            value = RayShare.from_header(value, f"{msg.TYPE}.share").to_header()
        header[name] = value
    frames: list = []
    arrays = []
    for name, spec in msg.ARRAYS.items():
        value = getattr(msg, name)
        if value is None:
            continue
        if isinstance(msg, Intensity) and name == "intensity":
            # one share's tally is float64 (the server sums before rounding); a whole one float32
            spec = _Arr(("<f8",) if msg.share is not None else ("<f4",), 1, nonnegative=True)
        arr = _as_wire_array(name, spec, value)
        if spec.finite and arr.dtype.kind == "f" and not np.isfinite(arr).all():
            bad = np.flatnonzero(~np.isfinite(arr))
            raise ProtocolError(
                f"array {name!r} has non-finite values at indices {bad[:10].tolist()}",
                code="non_finite",
            )
        arrays.append([name, arr.dtype.str, list(arr.shape)])
        frames.append(memoryview(arr).cast("B") if arr.size else b"")
    header["arrays"] = arrays
    try:
        packed = msgpack.packb(header, use_bin_type=True)
    except (OverflowError, TypeError, ValueError) as exc:
        raise ProtocolError(f"{msg.TYPE} header cannot be encoded: {exc}") from None
    return [packed] + frames


# --------------------------------------------------------------------------------------------
# decode
# --------------------------------------------------------------------------------------------


def _frame_len(frame) -> int:
    return frame.nbytes if isinstance(frame, memoryview) else len(frame)


def decode_header(frame0) -> dict:
    """Parse and minimally validate frame 0 (type, version). Raises ProtocolError."""
    if _frame_len(frame0) > MAX_HEADER_BYTES:
        raise LimitError(f"header frame is {_frame_len(frame0)} bytes, over {MAX_HEADER_BYTES}")
    try:
        header = msgpack.unpackb(
            bytes(frame0),
            raw=False,
            strict_map_key=True,
            max_str_len=MAX_STRING_BYTES,
            max_bin_len=MAX_STRING_BYTES,
            max_array_len=MAX_ARRAY_LEN,
            max_map_len=MAX_MAP_LEN,
            max_ext_len=0,
        )
    except Exception as exc:  # msgpack raises several types; all mean "not a header"
        if isinstance(exc, msgpack.StackError):
            raise LimitError(f"header nests deeper than {MAX_DEPTH} levels (deeper than the "
                             "msgpack parser's stack)") from None
        if isinstance(exc, ValueError) and " exceeds max_" in str(exc):
            raise LimitError(f"header value over a limit: {exc}") from None
        raise ProtocolError(f"header is not valid msgpack: {type(exc).__name__}: {exc}") from None
    if not isinstance(header, dict):
        raise ProtocolError(f"header must be a msgpack map, got {type(header).__name__}")
    mtype = header.get("type")
    check_header_shape(mtype[:40] if isinstance(mtype, str) else "header", header)
    if not isinstance(mtype, str):
        raise ProtocolError("header has no string field 'type'")
    v = header.get("v")
    if not isinstance(v, str):
        raise ProtocolError("header has no string field 'v' (protocol version)")
    if mtype != "error":  # an error must be readable across versions: it may be the refusal
        check_version(v)
    if mtype not in MESSAGE_TYPES:
        raise ProtocolError(f"unknown message type {mtype!r}", code="unknown_type")
    return header


def decode(frames: list, max_triangles: int = MAX_TRIANGLES) -> Message:
    """Decode ZeroMQ frames into a message object; raise ProtocolError naming what is wrong.

    Array frames are not copied: the returned arrays are read-only views of the frames.
    """
    if not frames:
        raise ProtocolError("empty message")
    total = sum(_frame_len(f) for f in frames)
    if total > MAX_MESSAGE_BYTES:
        raise LimitError(f"message is {total} bytes, over the limit of {MAX_MESSAGE_BYTES}")
    header = decode_header(frames[0])
    cls = MESSAGE_TYPES[header["type"]]
    kwargs: dict[str, Any] = {"v": header["v"]}
    for name, types in cls.HEADER.items():
        if name not in header:
            raise ProtocolError(f"{cls.TYPE} message lacks field {name!r}", code="missing_field")
        value = header[name]
        if isinstance(value, bool) and bool not in types:
            raise ProtocolError(f"{cls.TYPE}.{name} must be {types[0].__name__}, got bool")
        if not isinstance(value, types):
            raise ProtocolError(
                f"{cls.TYPE}.{name} must be {types[0].__name__}, got {type(value).__name__}",
                code="bad_field",
            )
        _check_finite_value(f"{cls.TYPE}.{name}", value)
        if types is _FLOAT:
            value = float(value)
        kwargs[name] = value
    for name, types in cls.OPTIONAL.items():
        if header.get(name) is None:
            continue  # absent (or nil): the extension is not in use
        value = header[name]
        if not isinstance(value, types) or isinstance(value, bool):
            raise ProtocolError(
                f"{cls.TYPE}.{name} must be {types[0].__name__}, got {type(value).__name__}",
                code="bad_field",
            )
        kwargs[name] = value
    declared = header.get("arrays", [])
    if not isinstance(declared, list):
        raise ProtocolError("header field 'arrays' must be a list")
    if len(declared) != len(frames) - 1:
        raise ProtocolError(
            f"header declares {len(declared)} array frame(s) but {len(frames) - 1} follow",
            code="frame_count",
        )
    for entry, frame in zip(declared, frames[1:]):
        if not (isinstance(entry, list) and len(entry) == 3):
            raise ProtocolError("each 'arrays' entry must be [name, dtype, shape]")
        name, dtype, shape = entry
        if not (isinstance(name, str) and isinstance(dtype, str)):
            raise ProtocolError(f"'arrays' entry {entry!r:.80}: name and dtype must be strings")
        spec = cls.ARRAYS.get(name)
        if spec is None:
            continue  # unknown extra array: tolerated, like unknown header fields
        if dtype not in spec.dtypes:
            raise ProtocolError(
                f"array {name!r} has dtype {dtype!r}; allowed: {', '.join(spec.dtypes)}",
                code="bad_dtype",
            )
        if not (
            isinstance(shape, list)
            and len(shape) == spec.ndim
            and all(isinstance(s, int) and not isinstance(s, bool) and s >= 0 for s in shape)
        ):
            raise ProtocolError(f"array {name!r} has an invalid shape {shape!r}")
        dt = np.dtype(dtype)
        expected = dt.itemsize * math.prod(shape)  # Python ints: no int64 wrap-around
        if _frame_len(frame) != expected:
            raise ProtocolError(
                f"array {name!r} declares shape {shape} ({expected} bytes) but its frame has "
                f"{_frame_len(frame)} bytes",
                code="bad_length",
            )
        if name == "stl":
            kwargs[name] = bytes(frame)
            continue
        arr = np.frombuffer(frame, dtype=dt).reshape(shape)
        if spec.finite and dt.kind == "f" and not np.isfinite(arr).all():
            bad = np.flatnonzero(~np.isfinite(arr))
            raise ProtocolError(
                f"array {name!r} has non-finite values at indices {bad[:10].tolist()}",
                code="non_finite",
            )
        if spec.nonnegative and arr.size and arr.min() < 0:
            bad = np.flatnonzero(arr < 0)
            raise ProtocolError(
                f"array {name!r} has negative values at indices {bad[:10].tolist()}",
                code="negative",
            )
        kwargs[name] = arr
    msg = cls(**kwargs)
    _validate_semantics(msg, max_triangles)
    return msg


def _validate_semantics(msg: Message, max_triangles: int) -> None:
    """Cross-field checks: per-triangle arrays match the STL's triangle count."""
    if isinstance(msg, Surface):
        n = stl_triangle_count(msg.stl, max_triangles)
        decode_stl(msg.stl, max_triangles)  # finite coordinates, named triangle indices
        if msg.temperature is None:
            raise ProtocolError("surface message lacks array 'temperature'", code="missing_field")
        if msg.temperature.shape[0] != n:
            raise ProtocolError(
                f"surface.temperature has {msg.temperature.shape[0]} values for {n} triangles",
                code="bad_length",
            )
    if isinstance(msg, Surface):
        BeamState.from_header(msg.beam, "surface.beam")
        msg.ray_share  # noqa: B018 - checks surface.share (ProtocolError naming the field)
    if isinstance(msg, Welcome):
        check_tracer_settings(msg.tracer)
        check_optics_settings(msg)
        if "profile" in msg.beam and msg.beam["profile"] is not None:
            _choice("welcome.beam.profile", msg.beam["profile"], PROFILES)
    if isinstance(msg, Intensity) and msg.intensity is None:
        raise ProtocolError("intensity message lacks array 'intensity'", code="missing_field")
    if isinstance(msg, Intensity):
        share = msg.ray_share  # ProtocolError naming intensity.share.index / .count
        want = "<f4" if share is None else "<f8"
        if msg.intensity.dtype.str != want:
            raise ProtocolError(
                f"array 'intensity' has dtype {msg.intensity.dtype.str!r}; "
                + ("an answer for one share (intensity.share) is float64 '<f8'" if share else
                   "an answer for the whole surface (no intensity.share) is float32 '<f4'"),
                code="bad_dtype")


def messages_equal(a: Message, b: Message) -> bool:
    """Bit-for-bit equality of two messages (arrays compared by bytes and dtype)."""
    if type(a) is not type(b):
        return False
    for f in dataclasses.fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, np.ndarray) or isinstance(y, np.ndarray):
            if x is None or y is None:
                return False
            xa, ya = np.asarray(x), np.asarray(y)
            if xa.shape != ya.shape or xa.dtype.str != ya.dtype.str or xa.tobytes() != ya.tobytes():
                return False
        elif x != y:
            return False
    return True


def stl_bytes_for(n_triangles: int) -> int:
    """Size in bytes of a binary STL with ``n_triangles`` triangles."""
    return 84 + TRIANGLE_BYTES * n_triangles
