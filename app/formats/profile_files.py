"""Road profile files: two-column CSV and UMTRI ERD text, read into a `RoadProfile`.

File parsing is input, not physics: the readers here hold every file to the limits of
:mod:`app.physics.profile` (sample count, extent, spacing, +-1 m elevations), the same as a JSON
profile, and name the line of the first bad value.
"""

from __future__ import annotations

import math
import re

import numpy as np

from app.physics.profile import (
    MAX_PROFILE_SAMPLES,
    ProfileError,
    RoadProfile,
    check_elevations,
    check_extent,
    check_sample_count,
    require,
)
from app.physics.resample import profile_from_samples

_NUMBER_SEPARATORS = re.compile(r"[,;\s]+")


def _to_floats(fields: list[str]) -> list[float] | None:
    """The fields as floats, or None if any is not a number."""
    try:
        return [float(f) for f in fields]
    except ValueError:
        return None


def _csv_fields(line: str) -> list[str]:
    if ";" in line:
        # Semicolon-separated files come from locales whose decimal mark is the comma.
        fields = [f.strip() for f in line.split(";")]
        return [f.replace(",", ".") if "." not in f else f for f in fields if f]
    return [f for f in _NUMBER_SEPARATORS.split(line.strip()) if f]


def parse_csv_profile(text: str) -> RoadProfile:
    """Read a two-column profile: x (m), elevation (m).

    Fields are separated by commas, semicolons (then a decimal comma is accepted) or whitespace.
    ``#`` starts a comment; empty lines are skipped; the first data line may be a header (any
    non-numeric line). Every value must be finite, x strictly increasing, |elevation| <= 1 m
    (`check_elevations`), and there may be at most `MAX_PROFILE_SAMPLES` rows; the profile is then
    held to `check_extent` (spacing, offset, length).

    Returns
    -------
    RoadProfile
        Via `profile_from_samples` (resampled to the median spacing if the spacing varies).

    Raises
    ------
    ProfileError
        Naming the line number of the first bad line.
    """
    line_numbers: list[int] = []
    rows: list[list[float]] = []
    header_seen = False
    for number, raw in enumerate(text.splitlines(), start=1):
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        values = _to_floats(_csv_fields(line))
        if values is None:
            if not rows and not header_seen:
                header_seen = True
                continue
            raise ProfileError(
                f"csv line {number}: expected two numbers 'x, elevation' in metres, got {line!r}"
            )
        if len(values) != 2:
            raise ProfileError(
                f"csv line {number}: expected 2 columns (x, elevation), got {len(values)}: {line!r}"
            )
        for name, value in zip(("x", "elevation"), values, strict=True):
            if not math.isfinite(value):
                raise ProfileError(f"csv line {number}: {name} must be a finite number, got {value}")
        require(
            len(rows) < MAX_PROFILE_SAMPLES,
            f"csv line {number}: more than {MAX_PROFILE_SAMPLES} data rows; at most "
            f"{MAX_PROFILE_SAMPLES} samples are accepted",
        )
        line_numbers.append(number)
        rows.append(values)
    require(len(rows) > 0, "csv: no data rows; expected lines 'x, elevation' in metres")
    require(len(rows) >= 2, f"csv: at least 2 data points are needed, got {len(rows)}")
    data = np.array(rows, dtype=np.float64)
    check_elevations(data[:, 1], lambda i: f"csv line {line_numbers[i]}")
    bad = np.flatnonzero(np.diff(data[:, 0]) <= 0)
    if bad.size:
        i = bad[0] + 1
        raise ProfileError(
            f"csv line {line_numbers[i]}: x must be strictly increasing ({data[i, 0]} after {data[i - 1, 0]})"
        )
    profile = profile_from_samples(data[:, 0], data[:, 1])
    check_extent(profile.x0_m, profile.dx_m, profile.elevation_m.size)
    return profile


# Length units of ERD UNITSNAM / XUNITS entries, metres per unit.
_ERD_UNITS_M = {
    "m": 1.0,
    "meter": 1.0,
    "meters": 1.0,
    "metre": 1.0,
    "metres": 1.0,
    "mm": 1e-3,
    "millimeter": 1e-3,
    "millimeters": 1e-3,
    "millimetre": 1e-3,
    "millimetres": 1e-3,
    "cm": 1e-2,
    "ft": 0.3048,
    "foot": 0.3048,
    "feet": 0.3048,
    "in": 0.0254,
    "inch": 0.0254,
    "inches": 0.0254,
}


def _erd_unit(value: str, keyword: str) -> float:
    tokens = value.split()
    require(bool(tokens), f"erd: the {keyword} line is empty; give a length unit (m, mm, ft, in)")
    unit = tokens[0].lower()
    require(
        unit in _ERD_UNITS_M,
        f"erd: unknown {keyword} unit {tokens[0]!r}; expected one of m, mm, cm, ft, in",
    )
    return _ERD_UNITS_M[unit]


def parse_erd_profile(text: str) -> RoadProfile:
    """Read a text ERD file (UMTRI ERD format, as written by RoadRuf and ProVAL); first channel.

    Layout, from the UMTRI ERD file specification (umtri.umich.edu, "The ERD File Specification",
    and Sayers & Karamihas, "ERD file format for storage and analysis of road profiles", the
    RoadRuf Reference Manual's Appendix A, c. 1997): a text header, then the data. The header's
    three required lines are (1) the identifier ``ERDFILEV2.00``, (2) a line of comma-separated
    numbers saying how the data are stored, and (3) a closing ``END``; optional lines between
    (2) and (3) begin with an 8-character keyword. Text data follow END in the same file; binary
    data live in a separate ``.bin`` file, which this reader does not take. A real LTPP profile
    header reads::

        ERDFILEV2.00
              3,   6295,     -1,      1,      5,       0.0250,     -1,
        TITLE   LTPP SPS Section 06B410SF: Run 1
        UNITSNAMmm      mm      mm
        XUNITS  m
        END

    On line 2, field 1 is the channel count NCHAN, field 2 the record count NPTS and field 6 the
    sample interval, in XUNITS (two independent public ERD readers take fields 2 and 6 so). The
    other fields describe the storage format and are not read here. UNITSNAM gives each channel's
    unit in 8-character columns. Each text record holds one value per channel.

    Returns
    -------
    RoadProfile
        Channel 1 in metres, ``x0_m = 0`` (ERD carries no position datum: shift it to the deck
        with ``RoadProfile(x0_m=..., dx_m=p.dx_m, elevation_m=p.elevation_m)``), ``dx_m`` the
        interval converted to metres.

    Raises
    ------
    ProfileError
        A missing identifier or END, a non-numeric or non-positive count or interval, more than
        `MAX_PROFILE_SAMPLES` records, a missing or unknown unit, a non-numeric datum or an
        elevation beyond +-1 m (with its line), a value count that does not match NCHAN x NPTS,
        or a spacing or length beyond `check_extent` (its offset is checked where it is placed).
    """
    lines = text.splitlines()
    require(bool(lines) and bool(text.strip()), "erd: the file is empty")
    require(
        lines[0].strip().upper().startswith("ERDFILE"),
        f"erd line 1: expected the ERD identifier 'ERDFILEV2.00', got {lines[0].strip()[:40]!r}",
    )
    require(len(lines) >= 2, "erd: line 2 (the NCHAN, NPTS, ..., interval line) is missing")
    fields = [f for f in re.split(r"[,\s]+", lines[1].strip()) if f]
    require(
        len(fields) >= 6,
        "erd line 2: expected at least 6 comma-separated numbers (NCHAN, NPTS, ..., interval), "
        f"got {len(fields)}: {lines[1].strip()!r}",
    )

    def count(index: int, name: str) -> int:
        try:
            value = int(fields[index])
        except ValueError:
            raise ProfileError(
                f"erd line 2: field {index + 1} ({name}) must be a whole number, got {fields[index]!r}"
            ) from None
        require(value >= 1, f"erd line 2: field {index + 1} ({name}) must be >= 1, got {value}")
        return value

    n_channels = count(0, "channel count NCHAN")
    n_records = count(1, "record count NPTS")
    check_sample_count(n_records, "erd line 2: field 2 (record count NPTS)")
    try:
        interval = float(fields[5])
    except ValueError:
        raise ProfileError(
            f"erd line 2: field 6 (sample interval) must be a number, got {fields[5]!r}"
        ) from None
    require(
        math.isfinite(interval) and interval > 0,
        f"erd line 2: field 6 (sample interval) must be > 0, got {fields[5]}",
    )

    end = next((i for i in range(2, len(lines)) if lines[i].strip().upper() == "END"), None)
    require(end is not None, "erd: the header has no END line; the data must follow a line 'END'")
    assert end is not None
    keywords: dict[str, str] = {}
    for line in lines[2:end]:
        for keyword in ("UNITSNAM", "XUNITS"):
            if line.upper().startswith(keyword):
                keywords.setdefault(keyword, line[len(keyword) :])
    for keyword, meaning in (("UNITSNAM", "elevations"), ("XUNITS", "the sample interval")):
        require(
            keyword in keywords,
            f"erd: the header has no {keyword} line, so the unit of {meaning} is unknown; "
            f"add e.g. '{keyword:<8}m'",
        )
    elevation_unit_m = _erd_unit(keywords["UNITSNAM"], "UNITSNAM")
    x_unit_m = _erd_unit(keywords["XUNITS"], "XUNITS")

    tokens: list[str] = []
    token_lines: list[int] = []
    for number, line in enumerate(lines[end + 1 :], start=end + 2):
        found = [f for f in re.split(r"[,\s]+", line.strip()) if f]
        tokens.extend(found)
        token_lines.extend([number] * len(found))
    expected = n_channels * n_records
    if len(tokens) != expected:
        hint = "" if tokens else " (binary ERD data in a .bin file is not supported: export text)"
        raise ProfileError(
            f"erd: line 2 declares {n_channels} channel(s) x {n_records} records = "
            f"{expected} values, but {len(tokens)} follow END{hint}"
        )
    try:
        values = np.array(tokens, dtype=np.float64)
    except ValueError:
        bad = next(i for i, token in enumerate(tokens) if _to_floats([token]) is None)
        raise ProfileError(f"erd line {token_lines[bad]}: {tokens[bad]!r} is not a number") from None
    bad_values = np.flatnonzero(~np.isfinite(values))
    if bad_values.size:
        i = bad_values[0]
        raise ProfileError(f"erd line {token_lines[i]}: values must be finite, got {tokens[i]!r}")
    elevation = values.reshape(n_records, n_channels)[:, 0] * elevation_unit_m
    check_elevations(elevation, lambda i: f"erd line {token_lines[i * n_channels]}")
    profile = RoadProfile(x0_m=0.0, dx_m=interval * x_unit_m, elevation_m=elevation)
    check_extent(profile.x0_m, profile.dx_m, profile.elevation_m.size)
    return profile
