"""Data spec strings: one text names any data source on every command.

Grammar: ``scheme[:target][?key=value&key=value]``; several specs joined by ``;`` are loaded
in order and concatenated. Each scheme is served by one source module, imported lazily so
that e.g. ``synthetic`` never pays for the InterGen loader (or ``mcap`` for our import).

A source loader has the signature ``load(target: str, params: Params) -> list[InteractionSequence]``
and raises :class:`SpecError` (or ``OSError``/``ValueError``, which are wrapped into one
naming the spec) for anything wrong with its input.
"""

from __future__ import annotations

import importlib
import logging
import os
from dataclasses import dataclass, field
from pathlib import Path
from urllib.parse import parse_qsl

from echo_model.data.types import InteractionSequence

log = logging.getLogger("echo_model.data.spec")

# scheme -> "module:function". mcap lives with the recording code (services area).
SOURCES: dict[str, str] = {
    "sbu": "echo_model.data.sbu:from_spec",
    "intergen": "echo_model.data.intergen:from_spec",
    "bvh": "echo_model.data.bvh:from_spec",
    "synthetic": "echo_model.data.synthetic:from_spec",
    "npz": "echo_model.data.npz:from_spec",
    "mcap": "echo_model.data.recording:load",
}

SHARED_ENV = "ECHO_HRI_SHARED"


class SpecError(ValueError):
    """A data spec (or a file it names) cannot be used.

    ``spec`` is the offending spec text or file path, ``reason`` what is wrong with it. Errors
    raised about a file inside a source are re-raised by :func:`load_one` naming both the spec
    and the file, so the user sees which spec and which file/line to fix.
    """

    def __init__(self, spec: str, reason: str) -> None:
        super().__init__(f"data spec {spec!r}: {reason}")
        self.spec = spec
        self.reason = reason


def shared_dir() -> Path:
    """The read-only shared folder beside the checkout (datasets, robot models).

    ``$ECHO_HRI_SHARED`` overrides it; the default is ``<repo>/../shared`` so nothing from
    there is ever copied into the repository.
    """
    env = os.environ.get(SHARED_ENV)
    if env:
        return Path(env).expanduser()
    return (Path(__file__).resolve().parents[2] / ".." / "shared").resolve()


@dataclass
class Params:
    """Query parameters of one spec, with typed getters that name the bad key in errors.

    Every key must be read by the loader; :meth:`finish` rejects any left over so a typo such
    as ``?seeed=1`` is an error instead of being silently ignored.
    """

    spec: str
    values: dict[str, str] = field(default_factory=dict)
    _used: set[str] = field(default_factory=set, repr=False)

    def _take(self, key: str) -> str | None:
        self._used.add(key)
        return self.values.get(key)

    def get_str(self, key: str, default: str | None = None, choices: tuple[str, ...] | None = None) -> str | None:
        raw = self._take(key)
        if raw is None:
            return default
        if choices is not None and raw not in choices:
            raise SpecError(self.spec, f"{key}={raw!r} must be one of {list(choices)}")
        return raw

    def get_int(self, key: str, default: int | None, minimum: int | None = None) -> int | None:
        raw = self._take(key)
        if raw is None:
            return default
        try:
            value = int(raw)
        except ValueError:
            raise SpecError(self.spec, f"{key}={raw!r} is not an integer") from None
        if minimum is not None and value < minimum:
            raise SpecError(self.spec, f"{key}={value} must be >= {minimum}")
        return value

    def get_float(self, key: str, default: float, positive: bool = False) -> float:
        raw = self._take(key)
        if raw is None:
            return default
        try:
            value = float(raw)
        except ValueError:
            raise SpecError(self.spec, f"{key}={raw!r} is not a number") from None
        if not value == value or value in (float("inf"), float("-inf")):
            raise SpecError(self.spec, f"{key}={raw!r} must be finite")
        if positive and value <= 0:
            raise SpecError(self.spec, f"{key}={value} must be > 0")
        return value

    def get_bool(self, key: str, default: bool) -> bool:
        raw = self._take(key)
        if raw is None:
            return default
        low = raw.lower()
        if low in ("1", "true", "yes", "on"):
            return True
        if low in ("0", "false", "no", "off"):
            return False
        raise SpecError(self.spec, f"{key}={raw!r} must be 0/1 (or true/false)")

    def get_list(self, key: str) -> list[str] | None:
        raw = self._take(key)
        if raw is None:
            return None
        items = [s.strip() for s in raw.split(",") if s.strip()]
        if not items:
            raise SpecError(self.spec, f"{key}= is empty")
        return items

    def finish(self) -> None:
        unknown = sorted(set(self.values) - self._used)
        if unknown:
            raise SpecError(self.spec, f"unknown parameter(s) {unknown}; known: {sorted(self._used)}")


@dataclass(frozen=True)
class DataSpec:
    """One parsed spec: ``scheme``, ``target`` (path or paths, may be empty) and raw query."""

    text: str
    scheme: str
    target: str
    query: dict[str, str]

    def params(self) -> Params:
        return Params(self.text, dict(self.query))


def parse(spec: str) -> DataSpec:
    """Split one spec (no ``;``) into scheme, target and query; checks the scheme is known."""
    text = spec.strip()
    if not text:
        raise SpecError(spec, "empty data spec")
    head, sep, query = text.partition("?")
    scheme, _, target = head.partition(":")
    scheme = scheme.strip().lower()
    if scheme not in SOURCES:
        raise SpecError(spec, f"unknown scheme {scheme!r}; known: {sorted(SOURCES)}")
    values: dict[str, str] = {}
    if sep:
        try:
            pairs = parse_qsl(query, keep_blank_values=True, strict_parsing=True)
        except ValueError as exc:
            raise SpecError(spec, f"bad query {query!r} ({exc}); expected key=value&key=value") from None
        for key, value in pairs:
            if key in values:
                raise SpecError(spec, f"parameter {key!r} given twice")
            values[key] = value
    return DataSpec(text, scheme, target.strip(), values)


def _loader(parsed: DataSpec):
    module_name, func_name = SOURCES[parsed.scheme].split(":")
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as exc:
        if exc.name == module_name:
            raise SpecError(parsed.text, f"source {parsed.scheme!r} is not available ({module_name} is missing)") from None
        raise
    try:
        return getattr(module, func_name)
    except AttributeError:
        raise SpecError(parsed.text, f"source {parsed.scheme!r}: {module_name} has no {func_name}()") from None


def load_one(spec: str) -> list[InteractionSequence]:
    """Load one spec (no ``;``)."""
    parsed = parse(spec)
    loader = _loader(parsed)
    params = parsed.params()
    try:
        seqs = loader(parsed.target, params)
        params.finish()
    except SpecError as exc:
        if exc.spec == parsed.text:
            raise
        raise SpecError(parsed.text, f"{exc.spec}: {exc.reason}") from exc
    except (OSError, ValueError) as exc:
        raise SpecError(parsed.text, str(exc)) from exc
    if seqs:
        log.info("%s: %d sequences", parsed.text, len(seqs))
    else:
        log.warning("%s: no sequences (filters exclude everything?)", parsed.text)
    return list(seqs)


def split_specs(spec: str) -> list[str]:
    parts = [p.strip() for p in spec.split(";")]
    if not any(parts):
        raise SpecError(spec, "empty data spec")
    if not all(parts):
        raise SpecError(spec, "empty entry between ';'")
    return parts


def load_many(specs: list[str] | tuple[str, ...]) -> list[InteractionSequence]:
    """Load several specs and concatenate them in order."""
    out: list[InteractionSequence] = []
    for spec in specs:
        out.extend(load_one(spec))
    return out


def load(spec: str) -> list[InteractionSequence]:
    """Load a spec string; ``a;b`` concatenates the sequences of ``a`` and ``b``."""
    return load_many(split_specs(spec))
