"""Rig profiles: named rig files, and which gains file a run uses for which rig (no rclpy).

Where a rig NAME is looked up, first hit wins:

1. every directory of ``$CARTPOLE_RIGS`` (``os.pathsep``-separated), else
   ``$XDG_CONFIG_HOME/cartpole_ros/rigs`` (default ``~/.config/cartpole_ros/rigs``):
   the user's own rigs, ``NAME.yaml``;
2. the package's ``config/rigs/`` (installed to ``share/cartpole_ros/config/rigs``):
   ``paper_table1`` (the default: Table 1 of the paper) and ``quanser_ip02``.

A spec with a ``/`` or ending in ``.yaml``/``.yml`` is a file path.

Gains for a run (:func:`select_gains`): the gains file given with ``--params`` (its
recorded rig sha256 and rate checked against the rig and rate of the run), else a
cached design for (rig file sha256, rate, default design) under
``$XDG_CACHE_HOME/cartpole_ros/gains`` (default ``~/.cache/cartpole_ros/gains``), else
the package's ``config/gains.yaml`` when it was made from the same rig file, else a
design made on the fly (and cached).  The caller prints which (one line).
"""

from __future__ import annotations

import math
import os
import re
from dataclasses import dataclass
from pathlib import Path

import yaml

from cartpole_ros.core.errors import CartpoleError
from cartpole_ros.core.rig import RigParams, load_rig, rig_file_hash
from cartpole_ros.core.paths import read_yaml

DEFAULT_RIG = "paper_table1"
RIGS_ENV = "CARTPOLE_RIGS"
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")
# The paper's Table 1 (the physical values a paper comparison makes sense for).
TABLE1 = {"M": 1.04, "m": 0.19, "l": 0.4, "K_t": 0.01, "R_a": 1.0, "r_1": 0.1, "K_b": 0.407, "g": 9.81}


class RigProfileError(CartpoleError):
    """An unknown rig name, or a gains file that does not belong to the rig or rate of the run."""


@dataclass(frozen=True)
class RigRef:
    """A rig file found for a spec: its name, path, where it came from, its sha256 and contents."""

    name: str
    path: Path
    source: str  # "user", "package" or "file"
    sha256: str
    rig: RigParams

    def describe(self) -> str:
        where = {"user": "user rig", "package": "shipped rig", "file": "rig file"}[self.source]
        return f"{self.name} ({where} {self.path}, {self.sha256[:19]})"


def user_rig_dirs() -> list[Path]:
    env = os.environ.get(RIGS_ENV, "").strip()
    if env:
        return [Path(p).expanduser() for p in env.split(os.pathsep) if p]
    base = os.environ.get("XDG_CONFIG_HOME") or str(Path.home() / ".config")
    return [Path(base) / "cartpole_ros" / "rigs"]


def shipped_rig_dir() -> Path:
    from cartpole_ros.core.paths import config_path

    return config_path("rigs/paper_table1.yaml").parent


def available_rigs() -> dict[str, Path]:
    """{name: path} of every rig a name can select (user rigs shadow shipped ones)."""
    found: dict[str, Path] = {}
    for directory in [*user_rig_dirs(), shipped_rig_dir()]:
        if directory.is_dir():
            for p in sorted(directory.glob("*.yaml")):
                found.setdefault(p.stem, p)
    return found


def is_path_spec(spec: str) -> bool:
    return "/" in spec or spec.endswith((".yaml", ".yml")) or spec.startswith(".")


def resolve_rig(spec: str | os.PathLike | None) -> RigRef:
    """The rig file for ``--rig NAME|FILE`` (None: the default rig, ``paper_table1``)."""
    spec = DEFAULT_RIG if spec is None else str(spec)
    if is_path_spec(spec):
        path = Path(spec).expanduser()
        if not path.is_file():
            raise RigProfileError(f"--rig {spec}: no such rig file")
        return _ref(path.stem, path, "file")
    if not _NAME.match(spec):
        raise RigProfileError(f"--rig {spec!r}: not a rig name (letters, digits, _ . -) nor a path to a .yaml file")
    for directory in user_rig_dirs():
        path = directory / f"{spec}.yaml"
        if path.is_file():
            return _ref(spec, path, "user")
    path = shipped_rig_dir() / f"{spec}.yaml"
    if path.is_file():
        return _ref(spec, path, "package")
    names = ", ".join(sorted(available_rigs())) or "none"
    dirs = ", ".join(str(d) for d in user_rig_dirs())
    raise RigProfileError(f"--rig {spec}: no rig of that name (available: {names}; user rigs go in {dirs} "
                          f"or ${RIGS_ENV})")


def _ref(name: str, path: Path, source: str) -> RigRef:
    rig = load_rig(path)
    return RigRef(name, path.resolve(), source, rig_file_hash(path), rig)


def is_paper_rig(rig: RigParams) -> bool:
    """True when the rig's physical values are the paper's Table 1 (a paper comparison applies)."""
    values = rig.as_dict()
    return all(math.isclose(values[k], v, rel_tol=1e-12, abs_tol=0.0) for k, v in TABLE1.items())


def display_rig_path(ref: RigRef) -> str:
    """The rig path as a gains file records it: package-relative for shipped rigs."""
    if ref.source == "package":
        return f"config/rigs/{ref.path.name}"
    return str(ref.path)


# --------------------------------------------------------------------------- gains for a run

@dataclass(frozen=True)
class GainsChoice:
    """The gains file a run uses and how it was chosen (``how`` is printed)."""

    path: Path
    rig: RigRef | None
    how: str


def design_record(doc: dict) -> dict:
    common = (doc.get("/**") or {}).get("ros__parameters") or {}
    record = common.get("design")
    return record if isinstance(record, dict) else {}


def gains_rate(doc: dict) -> float | None:
    common = (doc.get("/**") or {}).get("ros__parameters") or {}
    rate = common.get("rate_hz")
    return float(rate) if isinstance(rate, (int, float)) and not isinstance(rate, bool) else None


def _read_doc(path: Path) -> dict:
    doc = read_yaml(path, "parameter file", RigProfileError)
    if not isinstance(doc, dict):
        raise RigProfileError(f"{path}: not a ROS 2 parameter file (expected a mapping of node names)")
    return doc


def recorded_rig_path(record: dict) -> Path | None:
    """The rig file a gains file says it was made from (package-relative paths resolved)."""
    text = record.get("rig_file")
    if not isinstance(text, str) or not text:
        return None
    p = Path(text).expanduser()
    if p.is_absolute():
        return p
    from cartpole_ros.core.ament_env import share_dir

    try:
        return share_dir() / p
    except CartpoleError:
        return None


def check_gains_for_rig(path: Path, doc: dict, rig: RigRef | None, rate: float | None) -> list[str]:
    """Refuse (RigProfileError, one line) a gains file made for another rig or rate; return warnings.

    * with a rig: the file's ``design.rig_sha256`` must be the rig file's sha256;
    * without: the rig file the gains file names must still have the recorded sha256
      (a stale gains file after the rig was edited); a rig file that cannot be found
      is a warning;
    * with a rate: the file's ``rate_hz`` must be it.
    """
    warnings: list[str] = []
    record = design_record(doc)
    recorded = record.get("rig_sha256")
    if rate is not None:
        have = gains_rate(doc)
        if have is None or not math.isclose(have, rate, rel_tol=1e-12):
            raise RigProfileError(f"{path}: gains designed for {have:g} Hz, not --rate {rate:g} Hz: re-run "
                                  f"`cartpole design --rate {rate:g} -o FILE`" if have is not None else
                                  f"{path}: no rate_hz under /**: not a gains file made by `cartpole design`")
    if rig is not None:
        if recorded != rig.sha256:
            made = record.get("rig_file", "an unrecorded rig file")
            raise RigProfileError(f"{path}: gains were designed for rig {made} ({str(recorded)[:19]}), not for "
                                  f"{rig.name} ({rig.sha256[:19]}): run `cartpole design --rig {rig.name if rig.source != 'file' else rig.path} -o FILE`")
        return warnings
    if not isinstance(recorded, str):
        warnings.append(f"{path}: no design record (design.rig_sha256): cannot check which rig these gains are for")
        return warnings
    rig_path = recorded_rig_path(record)
    if rig_path is None or not rig_path.is_file():
        warnings.append(f"{path}: rig file {record.get('rig_file')!r} it was designed from is not found: "
                        "cannot check it is unchanged")
        return warnings
    now = rig_file_hash(rig_path)
    if now != recorded:
        raise RigProfileError(f"{path}: stale gains: rig file {rig_path} has changed since they were designed "
                              f"({recorded[:19]} -> {now[:19]}): re-run `cartpole design --rig {rig_path} -o {path}`")
    return warnings


# Keys a complete parameter file holds for each node it starts (what the design writes for the
# rig: without them a node would take the shipped Table 1 values as its defaults).
REQUIRED_KEYS = {
    "plant_node": ("sensor_rate_hz", "rate_hz", "rig"),
    "observer_node": ("L", "rate_hz", "Ad", "Bd", "C", "rig"),
    "controller_node": ("K", "Nbar", "rate_hz", "Ad", "Bd", "rig"),
}


def check_complete(path: Path, doc: dict, nodes=("plant", "observer", "controller")) -> None:
    """RigProfileError naming every missing key of a partial parameter file (no fill from Table 1)."""
    from cartpole_ros.core.rig import REQUIRED_FIELDS

    common = (doc.get("/**") or {}).get("ros__parameters") or {}
    missing: list[str] = []
    for short in nodes:
        name = short if short.endswith("_node") else f"{short}_node"
        own = (doc.get(name) or doc.get(f"/{name}") or {}).get("ros__parameters") or {}
        merged = {**common, **own}
        for key in REQUIRED_KEYS.get(name, ()):
            if key == "rig":
                rig = merged.get("rig")
                rig = rig if isinstance(rig, dict) else {}
                keys = [f"rig.{k}" for k in REQUIRED_FIELDS if k not in rig and f"rig.{k}" not in merged]
                if not any(k in rig for k in ("encoder_counts_cart", "cart_encoder_counts_per_metre")) and not any(
                        f"rig.{k}" in merged for k in ("encoder_counts_cart", "cart_encoder_counts_per_metre")):
                    keys.append("rig.encoder_counts_cart")
                missing += [f"{name}: {k}" for k in keys]
            elif key not in merged:
                missing.append(f"{name}: {key}")
    if missing:
        shown = ", ".join(missing[:8]) + (f", ... ({len(missing)} in all)" if len(missing) > 8 else "")
        raise RigProfileError(f"{path}: incomplete parameter file, missing {shown} (not filled from the "
                              "package's Table 1 gains: write a complete file with `cartpole design --rig R -o FILE`)")


def cache_dir() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "cartpole_ros" / "gains"


def _cache_path(rig: RigRef, rate: float) -> Path:
    return cache_dir() / f"{rig.name}-{rig.sha256.removeprefix('sha256:')[:16]}-{rate:g}hz.yaml"


def select_gains(rig_spec: str | None, params: str | os.PathLike | None, rate: float | None) -> GainsChoice:
    """The gains file of a run for ``--rig``, ``--params``, ``--rate`` (module docstring).

    Raises RigProfileError (one line) for a gains file made for another rig or rate, or a
    partial parameter file. Warnings are folded into ``how``.
    """
    rig = resolve_rig(rig_spec) if rig_spec is not None else None
    if params is not None:
        path = Path(params)
        if not path.is_file():
            raise RigProfileError(f"{path}: parameter file not found")
        doc = _read_doc(path)
        warnings = check_gains_for_rig(path, doc, rig, rate)
        how = f"gains {path} (given with --params" + (f", checked against rig {rig.name}" if rig else "") + ")"
        return GainsChoice(path.resolve(), rig, "; ".join([how, *warnings]))
    rig = rig or resolve_rig(None)
    from cartpole_ros.core.defaults import DEFAULT_RATE_HZ

    rate = DEFAULT_RATE_HZ if rate is None else float(rate)
    if not (math.isfinite(rate) and rate > 0):
        raise RigProfileError(f"--rate must be a positive number of Hz, got {rate:g}")
    try:
        from cartpole_ros.core.paths import config_path

        shipped = config_path("gains.yaml")
        doc = _read_doc(shipped)
        if design_record(doc).get("rig_sha256") == rig.sha256 and gains_rate(doc) == rate:
            return GainsChoice(shipped, rig, f"gains {shipped} (the package's design for this rig at {rate:g} Hz)")
    except CartpoleError:
        pass
    cached = _cache_path(rig, rate)
    if cached.is_file():
        try:
            doc = _read_doc(cached)
            if design_record(doc).get("rig_sha256") == rig.sha256 and gains_rate(doc) == rate:
                return GainsChoice(cached, rig, f"gains {cached} (cached design for this rig file at {rate:g} Hz)")
        except CartpoleError:
            pass
    from cartpole_ros.core.design import design
    from cartpole_ros.core.gains import write_gains

    d = design(rig.rig, rate_hz=rate)
    cached.parent.mkdir(parents=True, exist_ok=True)
    tmp = cached.with_suffix(f".tmp{os.getpid()}")
    write_gains(d, tmp, rig_file=display_rig_path(rig), rig_sha256=rig.sha256, rig_name=rig.name)
    os.replace(tmp, cached)
    return GainsChoice(cached, rig, f"gains designed now for this rig at {rate:g} Hz (default Q, R, observer "
                                    f"poles), cached at {cached}")
