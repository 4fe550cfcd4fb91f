"""The on-disk data set of (screw positions -> S-parameter sweep) pairs: one HDF5 file.

Layout (format ``tunekit-dataset``, version 1; every array row is one measured pair)::

    /frequencies_mhz   (P,)    float64   sweep frequencies, MHz, strictly ascending
    /screws            (N, m)  float64   screw positions (unit in attribute screw_unit)
    /s11               (N, P)  complex128  (HDF5 compound {r, i}, as h5py writes complex)
    /s21               (N, P)  complex128  optional
    /screw_low         (m,)    float64   lower screw limits of the sampled range
    /screw_high        (m,)    float64   upper screw limits

    attributes of / :
      format = "tunekit-dataset"      format_version = 1
      num_pairs         rows committed; rows past it belong to an unfinished chunk and are ignored
      screw_names       JSON list of m names
      screw_unit        "normalised" for [-3, 3] screws, else what the importer was told (e.g. "mm")
      frequency_unit    "MHz"
      spec              JSON {"passband_mhz": [f1, f2], "return_loss_db": ..., "insertion_loss_db": ...,
                              "rejection": [[start_mhz, stop_mhz, rejection_db], ...]} or "null"
      source            where the pairs came from ("sample", "csv", "touchstone")
      source_path       the recipe, CSV file or Touchstone folder
      recipe            the resolved recipe (TOML text) for sampled sets, else ""
      tunekit_version   version that created the file;  created_utc, updated_utc (ISO 8601)
      extra             JSON of anything else (sampling seed, unit seed, importer options)

The arrays are resizable and chunked; ``DatasetWriter`` appends whole chunks: it writes the rows,
flushes, then raises ``num_pairs`` and flushes again, so a collection interrupted at any point keeps
every finished chunk and resumes after it. One-shot writers (``write_dataset``, the importers) write
a temporary file next to the target and rename it, so a failed import leaves nothing behind.

A write that fails (a full disk) is a ``WriteError`` (exit 1) naming the file and the free space.
The writer opens files without HDF5's chunk cache, so rows reach the disk in the write that puts
them there and a failure is raised by that write; with the cache, a failed write surfaced only when
a handle was torn down (where h5py can only print it) and the interpreter crashed at exit. The file
is closed before the error is raised. Reading refuses
arrays that declare more than ``MAX_SWEEP_POINTS`` points or more bytes than the file could hold.
"""

from __future__ import annotations

import datetime as _dt
import errno
import json
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from tunekit.errors import TunekitError, WriteError
from tunekit.filters.base import RejectionMask, Spec
from tunekit.limits import MAX_RECORD_EXPANSION, MAX_SWEEP_POINTS, describe_bytes
from tunekit.writing import check_free_space, write_error

FORMAT = "tunekit-dataset"
FORMAT_VERSION = 1


class DatasetError(TunekitError):
    """A data set file or an import source is invalid; the message names the file and row or key."""


def _now() -> str:
    return _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")


def spec_to_dict(spec: Spec | None) -> dict[str, Any] | None:
    if spec is None:
        return None
    return {
        "passband_mhz": [float(spec.passband_mhz[0]), float(spec.passband_mhz[1])],
        "return_loss_db": float(spec.return_loss_db),
        "insertion_loss_db": None if spec.insertion_loss_db is None else float(spec.insertion_loss_db),
        "rejection": [[m.start_mhz, m.stop_mhz, m.rejection_db] for m in spec.rejection],
    }


def spec_from_dict(data: dict[str, Any] | None) -> Spec | None:
    if data is None:
        return None
    return Spec(
        passband_mhz=(float(data["passband_mhz"][0]), float(data["passband_mhz"][1])),
        return_loss_db=float(data["return_loss_db"]),
        insertion_loss_db=data.get("insertion_loss_db"),
        rejection=tuple(RejectionMask(*map(float, r)) for r in data.get("rejection", [])),
    )


@dataclass
class Dataset:
    """Pairs of screw positions and the sweeps measured there, in memory (numpy).

    Attributes:
        frequencies_mhz: ``(P,)`` ascending sweep frequencies, MHz.
        screws: ``(N, m)`` screw positions.
        s11: ``(N, P)`` complex S11.
        s21: ``(N, P)`` complex S21, or None.
        screw_names: ``m`` names.
        screw_low: ``(m,)`` lower limits of the sampled range.
        screw_high: ``(m,)`` upper limits.
        spec: the spec the filter is tuned to, when known.
        screw_unit: ``"normalised"`` or a physical unit (``"mm"``).
        source: ``sample``, ``csv`` or ``touchstone``.
        source_path: the recipe, file or folder the pairs came from.
        recipe: resolved recipe TOML of a sampled set.
        extra: further provenance (seeds, importer options).
        tunekit_version: the version that wrote the file (this one for a new set).
        created_utc: creation time, ISO 8601.
        path: the file it was read from, if any.
    """

    frequencies_mhz: np.ndarray
    screws: np.ndarray
    s11: np.ndarray
    s21: np.ndarray | None
    screw_names: list[str]
    screw_low: np.ndarray
    screw_high: np.ndarray
    spec: Spec | None = None
    screw_unit: str = "normalised"
    source: str = ""
    source_path: str = ""
    recipe: str = ""
    extra: dict[str, Any] = field(default_factory=dict)
    tunekit_version: str = ""
    created_utc: str = ""
    path: Path | None = None

    def __post_init__(self):
        import tunekit

        self.frequencies_mhz = np.asarray(self.frequencies_mhz, dtype=np.float64)
        self.screws = np.asarray(self.screws, dtype=np.float64).reshape(-1, len(self.screw_names))
        self.s11 = np.asarray(self.s11, dtype=np.complex128)
        self.s21 = None if self.s21 is None else np.asarray(self.s21, dtype=np.complex128)
        self.screw_low = np.asarray(self.screw_low, dtype=np.float64)
        self.screw_high = np.asarray(self.screw_high, dtype=np.float64)
        self.tunekit_version = self.tunekit_version or tunekit.__version__
        self.created_utc = self.created_utc or _now()
        check_arrays(self, where=str(self.path) if self.path else "data set")

    @property
    def num_pairs(self) -> int:
        return self.screws.shape[0]

    @property
    def num_screws(self) -> int:
        return len(self.screw_names)

    @property
    def num_points(self) -> int:
        return self.frequencies_mhz.shape[0]

    def header(self) -> dict[str, Any]:
        """What a writer needs to create a compatible file (everything but the rows)."""
        return dict(
            frequencies_mhz=self.frequencies_mhz, screw_names=self.screw_names, screw_low=self.screw_low,
            screw_high=self.screw_high, with_s21=self.s21 is not None, spec=self.spec, screw_unit=self.screw_unit,
            source=self.source, source_path=self.source_path, recipe=self.recipe, extra=self.extra,
        )

    def subset(self, rows) -> "Dataset":
        """The pairs at ``rows`` (an index array or slice), same header."""
        return Dataset(
            self.frequencies_mhz, self.screws[rows], self.s11[rows], None if self.s21 is None else self.s21[rows],
            list(self.screw_names), self.screw_low, self.screw_high, self.spec, self.screw_unit, self.source,
            self.source_path, self.recipe, dict(self.extra), self.tunekit_version, self.created_utc, self.path,
        )


#: the largest |S| a measured passive filter may show: 1, plus what a VNA's calibration leaves
PASSIVE_LIMIT = 1.0 + 1e-3
FREQUENCY_RULE = "sweep frequencies are finite, positive and strictly increasing, each point once"


def check_frequencies(frequencies_mhz: np.ndarray, where: str, point=lambda k: f"point {k + 1}") -> None:
    """Refuse a sweep grid that is not finite, not positive or not strictly increasing.

    Args:
        frequencies_mhz: ``(P,)`` MHz, after unit scaling (``1e308 GHz`` is ``inf`` MHz).
        where: the file, as a message names it.
        point: names point ``k`` in the file (``column 'S11_re@731'``, ``line 7 (frequency 731)``).
    """
    f = np.asarray(frequencies_mhz, dtype=np.float64)
    for bad, what in ((~np.isfinite(f), "not a finite frequency (is the unit or the exponent wrong?)"),
                      (~(f > 0), "not a positive frequency")):
        if bad.any():
            k = int(np.argmax(bad))
            raise DatasetError(f"{where}: {point(k)} is {f[k]:g} MHz, {what}; {FREQUENCY_RULE}")
    falls = ~(np.diff(f) > 0)
    if falls.any():
        k = int(np.argmax(falls)) + 1
        raise DatasetError(f"{where}: {point(k)} ({f[k]:g} MHz) does not exceed {point(k - 1)} before it "
                           f"({f[k - 1]:g} MHz); {FREQUENCY_RULE}")


def first_not_passive(s: np.ndarray | None) -> tuple[int, ...] | None:
    """The index of the first entry of ``s`` that is not finite or has ``|S| > PASSIVE_LIMIT``, or None."""
    if s is None:
        return None
    with np.errstate(invalid="ignore", over="ignore"):
        bad = ~(np.isfinite(s) & (np.abs(s) <= PASSIVE_LIMIT))
    return tuple(int(i) for i in np.argwhere(bad)[0]) if bad.any() else None


def passivity_problem(entry: str, name: str, value: complex, frequency_mhz: float) -> str:
    """The message for an S-parameter value ``first_not_passive`` found, at ``entry`` of a file."""
    value = complex(value)
    if not np.isfinite(value):
        return (f"{entry}: {name} at {frequency_mhz:g} MHz is not a finite number ({value.real:g}{value.imag:+g}j); "
                "remove the pair or fill in the measurement")
    return (f"{entry}: |{name}| = {abs(value):.6g} at {frequency_mhz:g} MHz exceeds {PASSIVE_LIMIT:g}; a passive filter "
            "returns at most the power it is fed (|S| <= 1, up to 1e-3 of calibration error): are the values in "
            "another unit (dB given as re/im?) or not normalised to the reference impedance?")


def check_arrays(data: Dataset, where: str) -> None:
    """Shapes agree, frequencies are finite, positive and ascend, nothing is NaN, limits are ordered."""
    n, m = data.screws.shape
    p = data.frequencies_mhz.shape[0]
    if data.frequencies_mhz.ndim != 1 or p < 2:
        raise DatasetError(f"{where}: frequencies_mhz must be a 1-D grid of at least 2 points, got shape {data.frequencies_mhz.shape}")
    check_frequencies(data.frequencies_mhz, f"{where}: frequencies_mhz")
    if len(set(data.screw_names)) != m:
        raise DatasetError(f"{where}: screw_names must be unique, got {data.screw_names}")
    for name, array in (("s11", data.s11), ("s21", data.s21)):
        if array is not None and array.shape != (n, p):
            raise DatasetError(f"{where}: {name} has shape {array.shape}, expected (num_pairs, num_points) = ({n}, {p})")
    for name, array in (("screw_low", data.screw_low), ("screw_high", data.screw_high)):
        if array.shape != (m,):
            raise DatasetError(f"{where}: {name} has shape {array.shape}, expected ({m},) for screws {data.screw_names}")
    if not np.all(data.screw_high > data.screw_low):
        k = int(np.argmax(~(data.screw_high > data.screw_low)))
        raise DatasetError(f"{where}: screw {data.screw_names[k]!r} has limits [{data.screw_low[k]:g}, {data.screw_high[k]:g}]; "
                           "the upper limit must exceed the lower")
    for name, array in (("screws", data.screws), ("s11", data.s11), ("s21", data.s21)):
        if array is not None and not np.all(np.isfinite(array)):
            row = int(np.argwhere(~np.isfinite(array).reshape(n, -1).all(axis=1))[0, 0])
            raise DatasetError(f"{where}: {name} of pair {row} holds NaN or Inf; remove that pair or fix the source")


def find_duplicate_states(screws: np.ndarray) -> tuple[int, int] | None:
    """The first two rows with identical screw positions, or None."""
    if screws.shape[0] < 2:
        return None
    _, first, inverse, counts = np.unique(screws, axis=0, return_index=True, return_inverse=True, return_counts=True)
    if np.all(counts == 1):
        return None
    group = int(np.argmax(counts > 1))
    rows = np.flatnonzero(inverse.reshape(-1) == group)
    return int(rows[0]), int(rows[1])


# ---------------------------------------------------------------------------------------------
# writing
# ---------------------------------------------------------------------------------------------


class DatasetWriter:
    """Appends whole chunks of pairs to a data set file, creating it or resuming it.

    An existing file is resumed only when its header matches (same screws, unit, spec, limits,
    frequency grid and S21 presence); otherwise it is an error naming the key that differs.

    Args:
        path: the ``.h5`` file.
        frequencies_mhz: ``(P,)`` sweep grid.
        screw_names: ``m`` names.
        screw_low: ``(m,)`` limits of the sampled range.
        screw_high: ``(m,)``.
        with_s21: whether rows carry S21.
        spec: the filter's spec, stored for the models fitted on the set.
        screw_unit: unit of the screw positions.
        source: provenance: ``sample``, ``csv``, ``touchstone``.
        source_path: provenance: recipe or file.
        recipe: resolved recipe TOML (sampled sets).
        extra: further provenance, JSON-serialisable.
        chunk_rows: HDF5 chunk size in rows.
    """

    def __init__(self, path: str | Path, *, frequencies_mhz, screw_names, screw_low, screw_high, with_s21: bool,
                 spec: Spec | None = None, screw_unit: str = "normalised", source: str = "", source_path: str = "",
                 recipe: str = "", extra: dict[str, Any] | None = None, chunk_rows: int = 256):
        import h5py

        import tunekit

        self.path = Path(path)
        self.with_s21 = with_s21
        frequencies_mhz = np.asarray(frequencies_mhz, dtype=np.float64)
        screw_low = np.asarray(screw_low, dtype=np.float64)
        screw_high = np.asarray(screw_high, dtype=np.float64)
        m, p = len(screw_names), frequencies_mhz.shape[0]
        header = dict(screw_names=json.dumps(list(screw_names)), screw_unit=screw_unit, spec=json.dumps(spec_to_dict(spec)))
        self._file = None
        self._arrays: dict[str, Any] = {}
        names = ["screws", "s11", "s21"] if with_s21 else ["screws", "s11"]
        if self.path.exists():
            self._file = _open_h5(self.path, "r+", rdcc_nbytes=0)
            try:
                self._check_resumable(frequencies_mhz, screw_low, screw_high, header)
                self._file.attrs["updated_utc"] = _now()
            except BaseException:
                self._abandon()
                raise
        else:
            check_free_space(self.path, (64 << 10) + 8 * p, "data set")
            try:
                self.path.parent.mkdir(parents=True, exist_ok=True)
                self._file = h5py.File(self.path, "w", rdcc_nbytes=0)
                f = self._file
                f.attrs.update(format=FORMAT, format_version=FORMAT_VERSION, num_pairs=0, frequency_unit="MHz",
                               source=source, source_path=str(source_path), tunekit_version=tunekit.__version__,
                               created_utc=_now(), updated_utc=_now(), extra=json.dumps(extra or {}), recipe=recipe,
                               **header)
                f.create_dataset("frequencies_mhz", data=frequencies_mhz)
                f.create_dataset("screw_low", data=screw_low)
                f.create_dataset("screw_high", data=screw_high)
                rows = max(1, min(chunk_rows, 4096))
                f.create_dataset("screws", shape=(0, m), maxshape=(None, m), dtype=np.float64, chunks=(rows, m))
                for name in names[1:]:
                    f.create_dataset(name, shape=(0, p), maxshape=(None, p), dtype=np.complex128, chunks=(rows, p))
            except (OSError, RuntimeError) as exc:
                raise self._failed(exc) from None
        self._arrays = {name: self._file[name] for name in names}
        self._flush()
        self.num_pairs = int(self._file.attrs["num_pairs"])
        self.num_screws, self.num_points = m, p

    def _check_resumable(self, frequencies_mhz, screw_low, screw_high, header) -> None:
        f = self._file
        where = f"data set {str(self.path)!r}"
        _check_format(f, where)
        for key, value in header.items():
            if str(f.attrs.get(key, "")) != value:
                raise DatasetError(f"{where} cannot be resumed: attribute {key!r} is {str(f.attrs.get(key))[:200]!r} in the file "
                                   f"but {value[:200]!r} now; write to a new --out file, or delete the old one")
        for key, value in (("frequencies_mhz", frequencies_mhz), ("screw_low", screw_low), ("screw_high", screw_high)):
            stored = f[key][:]
            if stored.shape != value.shape or not np.allclose(stored, value, rtol=1e-12, atol=0):
                raise DatasetError(f"{where} cannot be resumed: its {key} differ from the new pairs' "
                                   f"({stored.shape[0]} vs {value.shape[0]} values); write to a new --out file")
        if ("s21" in f) != self.with_s21:
            raise DatasetError(f"{where} cannot be resumed: it {'has' if 's21' in f else 'has no'} S21 and the new pairs "
                               f"{'do' if self.with_s21 else 'do not'}")

    def append(self, screws: np.ndarray, s11: np.ndarray, s21: np.ndarray | None = None) -> int:
        """Append one chunk of ``(k, m)`` screws and ``(k, P)`` sweeps; returns the new pair count."""
        screws = np.asarray(screws, dtype=np.float64)
        s11 = np.asarray(s11, dtype=np.complex128)
        k = screws.shape[0]
        if screws.shape != (k, self.num_screws) or s11.shape != (k, self.num_points):
            raise DatasetError(f"data set {str(self.path)!r}: a chunk of screws {screws.shape} and s11 {s11.shape} does not fit "
                               f"({self.num_screws} screws, {self.num_points} points)")
        if self.with_s21 and (s21 is None or np.shape(s21) != (k, self.num_points)):
            raise DatasetError(f"data set {str(self.path)!r} stores S21; the chunk has {None if s21 is None else np.shape(s21)}")
        f = self._file
        start, stop = self.num_pairs, self.num_pairs + k
        arrays = {"screws": screws, "s11": s11}
        if self.with_s21:
            arrays["s21"] = np.asarray(s21, dtype=np.complex128)
        check_free_space(self.path, sum(a.nbytes for a in arrays.values()), "data set")
        try:
            for name, array in arrays.items():
                self._arrays[name].resize(stop, axis=0)
                self._arrays[name][start:stop] = array
        except (OSError, RuntimeError) as exc:
            raise self._failed(exc) from None
        self._flush()
        # committed only now: a chunk cut off above is ignored on reading and overwritten on resume
        try:
            f.attrs["num_pairs"] = stop
            f.attrs["updated_utc"] = _now()
        except (OSError, RuntimeError) as exc:
            raise self._failed(exc) from None
        self._flush()
        self.num_pairs = stop
        return stop

    def _flush(self) -> None:
        """Flush the file with every array handle still open, so that a failed write is raised here."""
        try:
            self._file.flush()
        except (OSError, RuntimeError) as exc:
            raise self._failed(exc) from None

    def _failed(self, exc: BaseException) -> TunekitError:
        """The error of a failed HDF5 write, after the file is closed (a ``WriteError`` for a full disk)."""
        self._abandon()
        found = re.search(r"errno = (\d+)", str(exc))
        number = int(found.group(1)) if found else getattr(exc, "errno", None)
        if number is not None:
            return write_error(OSError(number, os.strerror(number)), self.path)
        return write_error(OSError(errno.EIO, f"HDF5 could not write ({str(exc).splitlines()[0][:200]})"), self.path)

    def _abandon(self) -> None:
        """Drop the array handles and close the file, whatever HDF5 still fails to write."""
        self._arrays = {}
        if self._file is not None:
            handle, self._file = self._file, None
            try:
                handle.close()
            except (OSError, RuntimeError):
                pass

    def close(self) -> None:
        if self._file is not None:
            self._flush()
            self._arrays = {}
            handle, self._file = self._file, None
            try:
                handle.close()
            except (OSError, RuntimeError) as exc:
                self._file = None
                raise self._failed(exc) from None

    def __enter__(self) -> "DatasetWriter":
        return self

    def __exit__(self, kind, value, traceback) -> None:
        if kind is None:
            self.close()
        else:  # the error in flight is the one to report
            self._abandon()


def write_dataset(path: str | Path, data: Dataset, chunk_rows: int = 256) -> Path:
    """Write ``data`` as a new file, atomically (temporary file, then rename over ``path``)."""
    path = Path(path)
    temporary = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    arrays = (data.screws, data.s11, data.s21, data.frequencies_mhz)
    check_free_space(path, sum(a.nbytes for a in arrays if a is not None) + (64 << 10), "data set")
    try:
        writer = DatasetWriter(temporary, **data.header(), chunk_rows=chunk_rows)
        try:
            writer.append(data.screws, data.s11, data.s21)
        finally:
            writer.close()
        os.replace(temporary, path)
    except (OSError, WriteError) as exc:
        temporary.unlink(missing_ok=True)  # first, so the free space reported counts without it
        cause = exc if isinstance(exc, OSError) else exc.os_error
        if cause is None:
            raise
        raise write_error(cause, path) from None
    finally:
        temporary.unlink(missing_ok=True)
    return path


# ---------------------------------------------------------------------------------------------
# reading
# ---------------------------------------------------------------------------------------------


def _open_h5(path: Path, mode: str, **options):
    import h5py

    try:
        return h5py.File(path, mode, **options)
    except OSError as exc:
        raise DatasetError(f"data set {str(path)!r} cannot be opened as HDF5 ({exc}); is it a tunekit data set "
                           "(tunekit dataset sample / tunekit dataset import)?") from None


def _check_format(f, where: str) -> None:
    if f.attrs.get("format") != FORMAT:
        raise DatasetError(f"{where} is HDF5 but not a tunekit data set (attribute 'format' is "
                           f"{f.attrs.get('format')!r}, expected {FORMAT!r})")
    version = _int_attr(f, "format_version", where, default=-1)
    if version != FORMAT_VERSION:
        raise DatasetError(f"{where} has format_version {version}; this tunekit reads version {FORMAT_VERSION}. "
                           f"It was written by tunekit {f.attrs.get('tunekit_version')!r}")
    for key in ("frequencies_mhz", "screws", "s11", "screw_low", "screw_high"):
        if key not in f:
            raise DatasetError(f"{where} lacks the array {key!r}; the file is damaged")
        if not hasattr(f[key], "shape"):
            raise DatasetError(f"{where}: {key!r} is an HDF5 group, not an array; the file is damaged")
    for key in ("s11", "s21"):
        if key in f and f[key].dtype.kind != "c":
            raise DatasetError(f"{where}: {key!r} is stored as {f[key].dtype} numbers, not complex; S-parameters are complex "
                               "(an HDF5 compound {r, i}, as h5py writes complex128), and reading real numbers as complex "
                               "would invent a phase of zero. Write the set again with its phase (tunekit dataset import)")
    for key in ("frequencies_mhz", "screws", "screw_low", "screw_high"):
        if f[key].dtype.kind not in "fiu":
            raise DatasetError(f"{where}: {key!r} is stored as {f[key].dtype}, not as real numbers; the file is damaged")
    if "num_pairs" not in f.attrs:
        raise DatasetError(f"{where} lacks the attribute 'num_pairs' (the committed rows); the file is damaged")
    n = _int_attr(f, "num_pairs", where)
    if not 0 <= n <= f["screws"].shape[0] or any(f[k].shape[0] < n for k in ("s11", *(["s21"] if "s21" in f else []))):
        raise DatasetError(f"{where}: num_pairs = {n}, but the arrays hold {f['screws'].shape[0]} rows; the file is damaged")
    _check_declared_size(f, n, where)


def _check_declared_size(f, n: int, where: str) -> None:
    """Refuse a file whose arrays declare more points than ``MAX_SWEEP_POINTS``, or more bytes to read than
    ``MAX_RECORD_EXPANSION`` times the file holds (an HDF5 array may declare rows it never stored)."""
    points = int(np.prod(f["frequencies_mhz"].shape, dtype=np.float64))
    if points > MAX_SWEEP_POINTS:
        raise DatasetError(f"{where}: frequencies_mhz declares {points:,} points, more than the {MAX_SWEEP_POINTS:,} a "
                           "sweep may have (tunekit.limits.MAX_SWEEP_POINTS); the file is damaged")

    def row_bytes(key: str) -> float:
        shape = f[key].shape
        return float(np.prod(shape[1:], dtype=np.float64)) * f[key].dtype.itemsize if len(shape) else 0.0

    rows = ("screws", "s11", *(["s21"] if "s21" in f else []))
    fixed = ("frequencies_mhz", "screw_low", "screw_high")
    declared = n * sum(row_bytes(k) for k in rows) + sum(
        float(np.prod(f[k].shape, dtype=np.float64)) * f[k].dtype.itemsize for k in fixed)
    size = os.path.getsize(f.filename)
    if declared > MAX_RECORD_EXPANSION * size + (1 << 20):
        raise DatasetError(f"{where}: its arrays declare {describe_bytes(declared)} for {n:,} pairs in a "
                           f"{describe_bytes(size)} file; tunekit reads at most {MAX_RECORD_EXPANSION} times a file's size "
                           "(tunekit.limits.MAX_RECORD_EXPANSION): the file is damaged or not a data set tunekit wrote")


def _int_attr(f, key: str, where: str, default: int | None = None) -> int:
    """An integer attribute of ``f``, refusing text, fractions and arrays with a message."""
    value = f.attrs.get(key, default)
    try:
        if isinstance(value, str | bytes) or int(value) != value:  # text such as "1" is not a version either
            raise ValueError
    except (TypeError, ValueError, OverflowError):
        raise DatasetError(f"{where}: attribute {key!r} is {value!r}, not an integer; the file is damaged") from None
    return int(value)


def read_dataset(path: str | Path) -> Dataset:
    """Read every committed pair of a data set file."""
    path = Path(path)
    if not path.is_file():
        raise DatasetError(f"data set {str(path)!r} does not exist" + (" (it is a folder)" if path.is_dir() else ""))
    where = f"data set {str(path)!r}"
    with _open_h5(path, "r") as f:
        _check_format(f, where)
        n = int(f.attrs["num_pairs"])
        try:
            names = json.loads(f.attrs["screw_names"])
            spec = spec_from_dict(json.loads(f.attrs.get("spec", "null")))
            extra = json.loads(f.attrs.get("extra", "{}"))
        except (ValueError, KeyError, TypeError) as exc:
            raise DatasetError(f"{where}: attribute screw_names, spec or extra is not valid JSON ({exc})") from None
        if not isinstance(names, list) or not all(isinstance(name, str) for name in names):
            raise DatasetError(f"{where}: attribute screw_names is {str(f.attrs['screw_names'])[:200]!r}, not a JSON list "
                               "of screw names; the file is damaged")
        if not isinstance(extra, dict):
            raise DatasetError(f"{where}: attribute extra is {str(f.attrs.get('extra'))[:200]!r}, not a JSON object; "
                               "the file is damaged")
        return Dataset(
            frequencies_mhz=f["frequencies_mhz"][:], screws=f["screws"][:n], s11=f["s11"][:n],
            s21=f["s21"][:n] if "s21" in f else None, screw_names=names, screw_low=f["screw_low"][:],
            screw_high=f["screw_high"][:], spec=spec, screw_unit=str(f.attrs.get("screw_unit", "normalised")),
            source=str(f.attrs.get("source", "")), source_path=str(f.attrs.get("source_path", "")),
            recipe=str(f.attrs.get("recipe", "")), extra=extra, tunekit_version=str(f.attrs.get("tunekit_version", "")),
            created_utc=str(f.attrs.get("created_utc", "")), path=path,
        )
