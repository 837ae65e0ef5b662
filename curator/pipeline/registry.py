"""Stage types: a name, a frozen params model, the tables it writes, a code version and a function.

Every module in ``curator.stages`` is imported by :func:`load_stages`, so adding a stage type is
adding one file there with an ``@stage(...)`` function.
"""

from __future__ import annotations

import importlib
import inspect
import pkgutil
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from curator.strict_model import StrictModel

if TYPE_CHECKING:
    from curator.pipeline.context import StageContext


class StageParams(StrictModel):
    """Base of every stage's params: frozen, unknown keys rejected, strict numbers
    (curator.strict_model), documented per field."""


PAPER_ONLY = "its code knows only the paper's six categories"
"""Why a stage type that does not declare ``categories`` runs with the paper's six only."""


def follows_categories(params: Any) -> str | None:
    """``categories`` of a stage type that uses whatever settings.categories names."""
    return None


def paper_only(params: Any) -> str:
    """``categories`` of a stage type that knows only the paper's six (the default)."""
    return PAPER_ONLY


@dataclass(frozen=True)
class StageType:
    name: str
    params: type[StageParams]
    outputs: tuple[str, ...]
    version: str
    fn: Callable[..., dict[str, Any] | None]
    needs: tuple[str, ...] = field(default=())  # tables the stage reads from its inputs
    # content of outside inputs (e.g. a recording's size and mtime), hashed into the cache key
    fingerprint: Callable[[Any], str] | None = None
    distributed: bool = False  # its units go through ctx.map_units, so executor: ray can run them
    # dotted params naming files or folders outside the workdir (a recording, a checkpoint), checked before anything runs
    paths: tuple[str, ...] = field(default=())
    # why these params need the paper's six categories (None: the stage follows settings.categories)
    categories: Callable[[Any], str | None] = paper_only

    @property
    def doc(self) -> str:
        return inspect.getdoc(self.fn) or ""

    @property
    def summary(self) -> str:
        return self.doc.splitlines()[0] if self.doc else ""


_REGISTRY: dict[str, StageType] = {}
_LOADED = False


def stage(
    name: str,
    *,
    params: type[StageParams],
    outputs: tuple[str, ...] = (),
    version: str = "1",
    needs: tuple[str, ...] = (),
    fingerprint: Callable[[Any], str] | None = None,
    distributed: bool = False,
    paths: tuple[str, ...] | None = None,
    categories: Callable[[Any], str | None] | None = None,
) -> Callable[[Callable[..., Any]], Callable[..., Any]]:
    """Register ``fn(ctx, params) -> summary dict`` as stage type ``name``.

    ``version`` is the stage's code version: bump it when the outputs for the same params change,
    so cached results are recomputed. ``needs`` lists tables the stage reads from its inputs, so a
    pipeline that lacks them is rejected before anything runs. ``fingerprint(params)`` returns a
    string describing files outside the workdir that the stage reads (a recording, a checkpoint),
    so replacing such a file at the same path invalidates the cache; a fingerprint with the
    attribute ``reads_inputs = True`` is called ``fingerprint(params, {input name: its folder})``
    (curator.pipeline.manifest.external_fingerprint). ``distributed`` says the
    stage runs its units through ``ctx.map_units``, so ``executor: ray`` applies to it. ``paths``
    names the params (dotted for a nested block: ``rosbag.path``) that hold such outside files or
    folders, so a missing one is refused with its YAML line before anything runs; by default the
    params a ``path_params_fingerprint`` hashes. ``categories(params)`` says why the stage, with
    these params, works with the paper's six categories only (the simulator's ground truth, the
    built-in detector), or None when it follows settings.categories (``follows_categories``); a
    type that does not say is taken to know only the six, so another set is refused before anything runs.
    """

    def register(fn: Callable[..., Any]) -> Callable[..., Any]:
        if name in _REGISTRY and _REGISTRY[name].fn is not fn:
            raise ValueError(f"stage type {name!r} registered twice")
        _REGISTRY[name] = StageType(name=name, params=params, outputs=tuple(outputs), version=version, fn=fn,
                                   needs=tuple(needs), fingerprint=fingerprint, distributed=distributed,
                                   paths=tuple(getattr(fingerprint, "path_params", ()) if paths is None else paths),
                                   **({} if categories is None else {"categories": categories}))
        return fn

    return register


def load_stages() -> dict[str, StageType]:
    """Import every module of ``curator.stages`` once and return the registry."""
    global _LOADED
    if not _LOADED:
        # The one import from the pipeline floor up to the stages floor (tests/test_layout.py allows
        # it): stage types register themselves when their module is imported, and they import this
        # registry, so the import waits until the first lookup, when this module is fully loaded.
        import curator.stages as pkg

        for info in sorted(pkgutil.iter_modules(pkg.__path__), key=lambda m: m.name):
            importlib.import_module(f"{pkg.__name__}.{info.name}")
        _LOADED = True
    return dict(sorted(_REGISTRY.items()))


def get_stage_type(name: str) -> StageType:
    types = load_stages()
    if name not in types:
        raise KeyError(f"unknown stage type {name!r}; known: {', '.join(types)}")
    return types[name]


def producers_of(table: str) -> list[str]:
    """Stage types that write ``table`` (for error messages)."""
    return [t.name for t in load_stages().values() if table in t.outputs]
