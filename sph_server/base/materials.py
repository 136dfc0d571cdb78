"""Material data for keyhole: one frozen dataclass per material, loaded from strict TOML.

Contract (``../shared/DESIGN.md``)::

    from sph_server.base.materials import load_material
    mat = load_material("iron")          # or "aluminium", or a path to a user's TOML file
    mat.T_vap, mat.H_v, mat.m_v          # K, J/kg, kg

The shipped files are ``sph_server/data/<name>.toml``. Each property is a TOML table with a
``source`` string and one of three forms:

* constant:            ``value = 7874.0``
* linear in T:         ``value = 36.349``, ``slope = 9.6207e-3`` (per K), ``T_ref = 1811.0``,
                       meaning ``value + slope (T - T_ref)``  (allowed for ``rho_l``, ``k_l``)
* table in T:          ``T = [...]``, ``values = [...]``, linear in between and held
                       constant outside (allowed for ``k_s``; at most :data:`MAX_TABLE` points)

Loading is strict: an unknown key, a missing property, a missing source, a non-finite,
negative or otherwise impossible value (``T_liquidus < T_solidus``, ``T_vap <= T_liquidus``,
``nu`` outside (-1, 0.5), a conductivity or density that turns non-positive between
``T_solidus`` and ``T_vap``, ...) raises :class:`MaterialError` naming the key and the file.

Attributes of :class:`Material` (SI):

=============== ======== =====================================================================
``rho_s``       kg/m³    solid density (room temperature)
``rho_l``       kg/m³    liquid density at ``T_liquidus``; ``drho_l_dT`` its slope (kg/(m³ K))
``c_s``         J/(kg K) solid heat capacity; an *effective* constant chosen so that
                         c_s (T_solidus − 300 K) equals the sensible enthalpy 300 K → T_m
``c_l``         J/(kg K) liquid heat capacity
``k_s``         W/(m K)  solid conductivity at 300 K; ``k_s_T`` (K) and ``k_s_values``
                         (W/(m K)) give the full table used by ``sph_server.heat.enthalpy``
``k_l``         W/(m K)  liquid conductivity at ``T_liquidus``; ``dk_l_dT`` its slope
``T_solidus``   K        start of melting (end of solidification)
``T_liquidus``  K        end of melting; equal to ``T_solidus`` for a pure metal (plateau)
``T_vap``       K        evaporation temperature at 1 atm (paper eq. 3's T_v)
``H_f``         J/kg     latent heat of fusion
``H_v``         J/kg     latent heat of evaporation
``m_v``         kg       mass of one vapour molecule
``sigma_m``     N/m      surface tension at ``T_solidus``; ``dsigma_dT`` (N/(m K)) its slope
``mu_l``        Pa s     dynamic viscosity of the liquid at ``T_liquidus``
``E``, ``nu``   Pa, –    Young's modulus and Poisson ratio (room temperature)
``alpha_lin``   1/K      linear thermal expansion coefficient
``optics_table``  –      name of the ray tracer's n, k table (``raytracer_client/data/*.csv``)
``sources``       –      ``{property: source}`` (read-only mapping)
``path``          –      file the material was read from
=============== ======== =====================================================================
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator, Mapping

from sph_server.base.toml_files import read_toml

__all__ = ["Material", "MaterialError", "load_material", "MAX_TABLE", "DATA_DIR"]

DATA_DIR = Path(__file__).parent.parent / "data"  # sph_server/data, beside base/
MAX_TABLE = 8  # most points of a tabulated property (fixed size of the numba params array)

# property -> the forms it may take
_CONSTANT, _LINEAR, _TABLE = "constant", "linear", "table"
_PROPERTIES: dict[str, tuple[str, ...]] = {
    "rho_s": (_CONSTANT,),
    "rho_l": (_CONSTANT, _LINEAR),
    "c_s": (_CONSTANT,),
    "c_l": (_CONSTANT,),
    "k_s": (_CONSTANT, _TABLE),
    "k_l": (_CONSTANT, _LINEAR),
    "T_solidus": (_CONSTANT,),
    "T_liquidus": (_CONSTANT,),
    "T_vap": (_CONSTANT,),
    "H_f": (_CONSTANT,),
    "H_v": (_CONSTANT,),
    "m_v": (_CONSTANT,),
    "sigma_m": (_CONSTANT,),
    "dsigma_dT": (_CONSTANT,),
    "mu_l": (_CONSTANT,),
    "E": (_CONSTANT,),
    "nu": (_CONSTANT,),
    "alpha_lin": (_CONSTANT,),
}
_POSITIVE = {"rho_s", "rho_l", "c_s", "c_l", "k_s", "k_l", "T_solidus", "T_liquidus",
             "T_vap", "H_f", "H_v", "m_v", "sigma_m", "mu_l", "E", "alpha_lin"}
_TOP_LEVEL = {"name", "optics_table"} | set(_PROPERTIES)


class Sources(Mapping):
    """Read-only, picklable ``{property: source}`` mapping (a run must pickle for Dask)."""

    def __init__(self, items):
        self._d = dict(items)

    def __getitem__(self, key: str) -> str:
        return self._d[key]

    def __iter__(self) -> Iterator[str]:
        return iter(self._d)

    def __len__(self) -> int:
        return len(self._d)

    def __hash__(self) -> int:
        return hash(tuple(sorted(self._d.items())))

    def __repr__(self) -> str:
        return f"Sources({self._d!r})"


class MaterialError(ValueError):
    """A material file is missing, malformed, or holds an impossible value."""


@dataclass(frozen=True)
class Material:
    """Thermophysical data of one material, SI units (see the module docstring)."""

    name: str
    rho_s: float
    rho_l: float
    drho_l_dT: float
    c_s: float
    c_l: float
    k_s: float
    k_s_T: tuple[float, ...]
    k_s_values: tuple[float, ...]
    k_l: float
    dk_l_dT: float
    T_solidus: float
    T_liquidus: float
    T_vap: float
    H_f: float
    H_v: float
    m_v: float
    sigma_m: float
    dsigma_dT: float
    mu_l: float
    E: float
    nu: float
    alpha_lin: float
    optics_table: str
    sources: Mapping[str, str]
    path: str

    def k_solid(self, T: float) -> float:
        """Solid conductivity W/(m K) at T [K]: the table, linear between, clamped outside."""
        return _interp_clamped(T, self.k_s_T, self.k_s_values)

    def k_liquid(self, T: float) -> float:
        """Liquid conductivity W/(m K) at T [K]: k_l + dk_l_dT (T − T_liquidus)."""
        return self.k_l + self.dk_l_dT * (T - self.T_liquidus)

    def rho_liquid(self, T: float) -> float:
        """Liquid density kg/m³ at T [K]: rho_l + drho_l_dT (T − T_liquidus)."""
        return self.rho_l + self.drho_l_dT * (T - self.T_liquidus)


def _interp_clamped(T, xs, ys):
    if T <= xs[0]:
        return ys[0]
    for i in range(1, len(xs)):
        if T <= xs[i]:
            w = (T - xs[i - 1]) / (xs[i] - xs[i - 1])
            return ys[i - 1] + w * (ys[i] - ys[i - 1])
    return ys[-1]


def _number(x, key, path) -> float:
    if isinstance(x, bool) or not isinstance(x, (int, float)):
        raise MaterialError(f"{path}: '{key}' must be a number, got {x!r}")
    x = float(x)
    if not math.isfinite(x):
        raise MaterialError(f"{path}: '{key}' must be finite, got {x!r}")
    return x


def _parse_property(key, entry, path):
    """Return (form, data, source) of one property table."""
    if not isinstance(entry, dict):
        raise MaterialError(f"{path}: '{key}' must be a table with 'value' and 'source'")
    allowed = _PROPERTIES[key]
    keys = set(entry)
    if _TABLE in allowed and "T" in keys:
        form, expected = _TABLE, {"T", "values", "source"}
    elif _LINEAR in allowed and "slope" in keys:
        form, expected = _LINEAR, {"value", "slope", "T_ref", "source"}
    else:
        form, expected = _CONSTANT, {"value", "source"}
    unknown = keys - expected
    if unknown:
        raise MaterialError(
            f"{path}: unknown key '{key}.{sorted(unknown)[0]}' (a {form} property has "
            f"{sorted(expected)}; '{key}' may be {', '.join(allowed)})")
    missing = expected - keys
    if missing:
        raise MaterialError(f"{path}: missing key '{key}.{sorted(missing)[0]}'")
    source = entry["source"]
    if not isinstance(source, str) or not source.strip():
        raise MaterialError(f"{path}: '{key}.source' must be a non-empty string")
    if form == _TABLE:
        Ts, vs = entry["T"], entry["values"]
        if not isinstance(Ts, list) or not isinstance(vs, list) or len(Ts) != len(vs):
            raise MaterialError(f"{path}: '{key}.T' and '{key}.values' must be lists of equal length")
        if not 1 <= len(Ts) <= MAX_TABLE:
            raise MaterialError(f"{path}: '{key}' table must have 1..{MAX_TABLE} points, has {len(Ts)}")
        Ts = tuple(_number(t, f"{key}.T", path) for t in Ts)
        vs = tuple(_number(v, f"{key}.values", path) for v in vs)
        if any(b <= a for a, b in zip(Ts, Ts[1:])):
            raise MaterialError(f"{path}: '{key}.T' must be strictly increasing")
        if Ts[0] <= 0.0:
            raise MaterialError(f"{path}: '{key}.T' must be positive (K)")
        return form, (Ts, vs), source
    if form == _LINEAR:
        return form, (_number(entry["value"], f"{key}.value", path),
                      _number(entry["slope"], f"{key}.slope", path),
                      _number(entry["T_ref"], f"{key}.T_ref", path)), source
    return form, _number(entry["value"], f"{key}.value", path), source


def _resolve_path(name_or_path) -> Path:
    p = Path(name_or_path)
    if p.suffix.lower() == ".toml" or p.exists() or len(p.parts) > 1:
        return p
    shipped = DATA_DIR / f"{name_or_path}.toml"
    if not shipped.exists():
        names = sorted(f.stem for f in DATA_DIR.glob("*.toml"))
        raise MaterialError(f"unknown material '{name_or_path}': shipped materials are {names}, "
                            "or give the path of a TOML file")
    return shipped


def load_material(name_or_path: str | Path) -> Material:
    """Load a material by shipped name (``"iron"``, ``"aluminium"``) or TOML path.

    Parameters
    ----------
    name_or_path : str or Path
        A name of a file in ``sph_server/data`` (without ``.toml``), or a path to a TOML file
        in the format of the module docstring.

    Returns
    -------
    Material
        Frozen dataclass with SI attributes.

    Raises
    ------
    MaterialError
        (a ValueError) naming the offending key and the file.
    """
    path = _resolve_path(name_or_path)
    doc = read_toml(path, MaterialError, "material")

    for key in doc:
        if key not in _TOP_LEVEL:
            raise MaterialError(f"{path}: unknown key '{key}' (known: {sorted(_TOP_LEVEL)})")
    for key in ("name", "optics_table", *_PROPERTIES):
        if key not in doc:
            raise MaterialError(f"{path}: missing key '{key}'")
    for key in ("name", "optics_table"):
        if not isinstance(doc[key], str) or not doc[key].strip():
            raise MaterialError(f"{path}: '{key}' must be a non-empty string")

    vals: dict[str, object] = {}
    sources: dict[str, str] = {}
    forms: dict[str, str] = {}
    for key in _PROPERTIES:
        forms[key], vals[key], sources[key] = _parse_property(key, doc[key], path)

    T_sol, T_liq, T_vap = vals["T_solidus"], vals["T_liquidus"], vals["T_vap"]

    # temperature-dependent properties -> value at the reference point + slope / table
    if forms["k_s"] == _TABLE:
        k_s_T, k_s_values = vals["k_s"]
    else:
        k_s_T, k_s_values = (300.0,), (vals["k_s"],)
    k_s_300 = _interp_clamped(300.0, k_s_T, k_s_values)
    lin = {}
    for key in ("rho_l", "k_l"):
        if forms[key] == _LINEAR:
            v, slope, T_ref = vals[key]
            lin[key] = (v + slope * (T_liq - T_ref), slope)
        else:
            lin[key] = (vals[key], 0.0)

    # positivity
    checks = {k: vals[k] for k in _POSITIVE if forms[k] == _CONSTANT}
    checks["rho_l"], checks["k_l"] = lin["rho_l"][0], lin["k_l"][0]
    for key, v in checks.items():
        if not v > 0.0:
            raise MaterialError(f"{path}: '{key}' must be positive, got {v!r}")
    if min(k_s_values) <= 0.0:
        raise MaterialError(f"{path}: 'k_s.values' must be positive, got {min(k_s_values)!r}")
    for key in ("rho_l", "k_l"):
        at_vap = lin[key][0] + lin[key][1] * (T_vap - T_liq)
        if not at_vap > 0.0:
            raise MaterialError(f"{path}: '{key}' becomes non-positive ({at_vap:.4g}) at T_vap = {T_vap} K")
    if T_liq < T_sol:
        raise MaterialError(f"{path}: 'T_liquidus' ({T_liq}) must be >= 'T_solidus' ({T_sol})")
    if not T_vap > T_liq:
        raise MaterialError(f"{path}: 'T_vap' ({T_vap}) must be > 'T_liquidus' ({T_liq})")
    if not -1.0 < vals["nu"] < 0.5:
        raise MaterialError(f"{path}: 'nu' must lie in (-1, 0.5), got {vals['nu']!r}")

    return Material(
        name=doc["name"], rho_s=vals["rho_s"], rho_l=lin["rho_l"][0], drho_l_dT=lin["rho_l"][1],
        c_s=vals["c_s"], c_l=vals["c_l"], k_s=k_s_300, k_s_T=tuple(k_s_T),
        k_s_values=tuple(k_s_values), k_l=lin["k_l"][0], dk_l_dT=lin["k_l"][1],
        T_solidus=T_sol, T_liquidus=T_liq, T_vap=T_vap, H_f=vals["H_f"], H_v=vals["H_v"],
        m_v=vals["m_v"], sigma_m=vals["sigma_m"], dsigma_dT=vals["dsigma_dT"],
        mu_l=vals["mu_l"], E=vals["E"], nu=vals["nu"], alpha_lin=vals["alpha_lin"],
        optics_table=doc["optics_table"], sources=Sources(sources), path=str(path),
    )
