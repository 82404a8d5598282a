"""Counts-to-SI calibration of the Net F/T: from ``netftapi2.xml`` over HTTP or parameters.

The box's web server describes its active configuration in ``/netftapi2.xml`` (root
``<netft>``): ``cfgcpf`` / ``cfgcpt`` are counts per force / torque unit, ``scfgfu`` /
``scfgtu`` name those units (e.g. ``N``, ``lbf``, ``kgf``; ``Nm``, ``N-mm``, ``lbf-in``),
``comrdtrate`` is the RDT output rate [Hz] and ``cfgmr`` the rated ranges in those units.
A reading in SI is ``counts / counts_per_unit * si_per_unit``.
"""

from __future__ import annotations

import http.client
import logging
import re
import xml.etree.ElementTree as ET
from dataclasses import dataclass

import numpy as np

from netft_node.errors import CalibrationError

_log = logging.getLogger(__name__)

XML_PATH = "/netftapi2.xml"
MAX_XML_BYTES = 64 * 1024

_LBF = 4.4482216152605  # [N] pound-force
_KGF = 9.80665  # [N] kilogram-force
_INCH = 0.0254  # [m]
_FOOT = 0.3048  # [m]

# Canonical unit name -> SI per unit. Keys of the alias tables are lower case with '-', ' ',
# '.', '·' and '*' removed, so "N-m", "Nm", "N·m" and "n m" are one unit.
FORCE_UNITS: dict[str, float] = {
    "N": 1.0, "lbf": _LBF, "klbf": 1000.0 * _LBF, "kN": 1000.0, "kgf": _KGF,
    "gf": _KGF / 1000.0, "mN": 0.001,
}
TORQUE_UNITS: dict[str, float] = {
    "Nm": 1.0, "Nmm": 0.001, "lbf-in": _LBF * _INCH, "lbf-ft": _LBF * _FOOT,
    "kgf-cm": _KGF * 0.01, "kNm": 1000.0, "gf-cm": _KGF * 1e-5, "kgf-m": _KGF,
}
_FORCE_ALIASES = {
    "n": "N", "newton": "N", "newtons": "N", "lbf": "lbf", "lb": "lbf", "lbs": "lbf",
    "pound": "lbf", "klbf": "klbf", "klb": "klbf", "kn": "kN", "kgf": "kgf", "kg": "kgf",
    "gf": "gf", "g": "gf", "mn": "mN",
}
_TORQUE_ALIASES = {
    "nm": "Nm", "newtonmeter": "Nm", "nmm": "Nmm", "lbfin": "lbf-in", "lbin": "lbf-in",
    "inlb": "lbf-in", "inlbf": "lbf-in", "lbfft": "lbf-ft", "lbft": "lbf-ft",
    "ftlb": "lbf-ft", "ftlbf": "lbf-ft", "kgfcm": "kgf-cm", "kgcm": "kgf-cm",
    "knm": "kNm", "gfcm": "gf-cm", "gcm": "gf-cm", "kgfm": "kgf-m", "kgm": "kgf-m",
}


def _unit_key(text: str) -> str:
    return re.sub(r"[\s\-.·*]", "", text).lower()


def _unit_to_si(unit: str, aliases: dict[str, str], units: dict[str, float],
                what: str) -> float:
    canon = aliases.get(_unit_key(unit))
    if canon is None:
        raise CalibrationError(f"unknown {what} unit {unit!r} (known: {', '.join(units)})")
    return units[canon]


def force_unit_to_si(unit: str) -> float:
    """Return newtons per ``unit`` (any spelling the box uses).

    Raises:
        CalibrationError: unknown unit.
    """
    return _unit_to_si(unit, _FORCE_ALIASES, FORCE_UNITS, "force")


def torque_unit_to_si(unit: str) -> float:
    """Return newton-metres per ``unit`` (any spelling the box uses).

    Raises:
        CalibrationError: unknown unit.
    """
    return _unit_to_si(unit, _TORQUE_ALIASES, TORQUE_UNITS, "torque")


@dataclass(frozen=True)
class Calibration:
    """How counts become SI.

    Attributes:
        counts_per_force: counts per ``force_unit``.
        counts_per_torque: counts per ``torque_unit``.
        force_unit: the box's force unit name.
        torque_unit: the box's torque unit name.
        rdt_rate: RDT output rate [Hz] the box reports, None if unknown.
        source: where it came from ("http://host:port/netftapi2.xml" or "parameters").
    """

    counts_per_force: float
    counts_per_torque: float
    force_unit: str = "N"
    torque_unit: str = "Nm"
    rdt_rate: float | None = None
    source: str = "parameters"

    def __post_init__(self) -> None:
        for name in ("counts_per_force", "counts_per_torque"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise CalibrationError(f"{name} {value!r} must be a positive number")
        force_unit_to_si(self.force_unit)
        torque_unit_to_si(self.torque_unit)
        if self.rdt_rate is not None and not (np.isfinite(self.rdt_rate) and self.rdt_rate > 0):
            raise CalibrationError(f"rdt_rate {self.rdt_rate!r} must be positive")

    @property
    def newton_per_count(self) -> float:
        """[N/count]."""
        return force_unit_to_si(self.force_unit) / self.counts_per_force

    @property
    def newton_metre_per_count(self) -> float:
        """[N·m/count]."""
        return torque_unit_to_si(self.torque_unit) / self.counts_per_torque

    def scale(self) -> np.ndarray:
        """Return the (6,) SI-per-count factors of Fx, Fy, Fz, Tx, Ty, Tz."""
        f, t = self.newton_per_count, self.newton_metre_per_count
        return np.array([f, f, f, t, t, t])

    def to_si(self, counts: np.ndarray) -> np.ndarray:
        """Convert (..., 6) counts to N and N·m (float64)."""
        return np.asarray(counts, dtype=np.float64) * self.scale()

    def describe(self) -> str:
        """One line for logs and diagnostics."""
        rate = f", {self.rdt_rate:g} Hz" if self.rdt_rate else ""
        return (f"{self.counts_per_force:g} counts/{self.force_unit}, "
                f"{self.counts_per_torque:g} counts/{self.torque_unit}{rate} "
                f"from {self.source}")


def _element(root: ET.Element, tag: str, required: bool = True) -> str | None:
    node = root.find(tag)
    if node is None:
        node = root.find(f".//{tag}")
    if node is None or node.text is None or not node.text.strip():
        if required:
            raise CalibrationError(f"netftapi2.xml has no <{tag}> value")
        return None
    return node.text.strip()


def _number(tag: str, text: str) -> float:
    try:
        return float(text)
    except ValueError as err:
        raise CalibrationError(f"<{tag}> is {text!r}, not a number") from err


def parse_netftapi2(xml_text: str | bytes, source: str = "netftapi2.xml") -> Calibration:
    """Parse the box's ``netftapi2.xml`` into a :class:`Calibration`.

    Raises:
        CalibrationError: too large, not XML, DTDs/entities, missing or bad elements.
    """
    if isinstance(xml_text, bytes):
        xml_text = xml_text.decode("utf-8", errors="replace")
    if len(xml_text) > MAX_XML_BYTES:
        raise CalibrationError(
            f"netftapi2.xml of {len(xml_text)} characters, at most {MAX_XML_BYTES}")
    if "<!DOCTYPE" in xml_text or "<!ENTITY" in xml_text:
        raise CalibrationError("netftapi2.xml declares a DTD or entities: refused")
    try:
        root = ET.fromstring(xml_text)
    except ET.ParseError as err:
        raise CalibrationError(f"netftapi2.xml is malformed: {err}") from err
    cpf = _number("cfgcpf", _element(root, "cfgcpf"))
    cpt = _number("cfgcpt", _element(root, "cfgcpt"))
    force_unit = _element(root, "scfgfu")
    torque_unit = _element(root, "scfgtu")
    rate_text = _element(root, "comrdtrate", required=False)
    rate = _number("comrdtrate", rate_text) if rate_text is not None else None
    return Calibration(cpf, cpt, force_unit, torque_unit, rate or None, source)


def fetch_calibration(host: str, port: int, timeout: float = 2.0) -> Calibration:
    """GET ``/netftapi2.xml`` from the box and parse it.

    Args:
        host: the box's address.
        port: its web server port (80 on a real box).
        timeout: connect and read timeout [s].

    Raises:
        CalibrationError: no answer, HTTP error, oversized or malformed document.
    """
    source = f"http://{host}:{port}{XML_PATH}"
    conn = http.client.HTTPConnection(host, port, timeout=timeout)
    try:
        conn.request("GET", XML_PATH, headers={"Accept": "application/xml"})
        resp = conn.getresponse()
        body = resp.read(MAX_XML_BYTES + 1)
        if resp.status != 200:
            raise CalibrationError(f"{source}: HTTP {resp.status} {resp.reason}")
    except (OSError, http.client.HTTPException) as err:
        raise CalibrationError(f"{source}: {type(err).__name__}: {err}") from err
    finally:
        conn.close()
    if len(body) > MAX_XML_BYTES:
        raise CalibrationError(f"{source}: document larger than {MAX_XML_BYTES} bytes")
    cal = parse_netftapi2(body, source)
    _log.info("calibration: %s", cal.describe())
    return cal
