"""Pipeline files: a workdir, a seed, shared settings and a list of named stages.

``load_pipeline`` validates the whole file before anything runs and reports every problem with its
place (``stages[3].params.threshold``) and, where the YAML has one, its line.
"""

from __future__ import annotations

import difflib
import glob
import re
import types
import typing
from collections.abc import Collection, Iterable, Sequence
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Annotated, Any, Literal, Union

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, create_model, field_validator

from curator.categories import CATEGORIES, CategoryError, CategorySet, category_set
from curator.device import Precision
from curator.pipeline.executor import ExecutorName, RaySettings
from curator.pipeline.registry import StageParams, StageType, load_stages, producers_of
from curator.strict_model import StrictModel

STAGE_NAME = r"^[A-Za-z][A-Za-z0-9_-]*$"


class CategoryEntry(StrictModel):
    """A category with its COCO class spelled out (a plain name is enough when it is a COCO class
    or a new one)."""

    name: str = Field(description="The category's name (letters, digits, '_', '.', '-'), as tables, exports and reports write it.")
    coco: int | str | None = Field(
        None, description="Its COCO 2017 class, by id (1..90) or name ('cup', 'potted plant'), for torchvision COCO models; "
        "default: the COCO class the name spells, if any (else none: a head fine-tuned for it predicts it).")


class Settings(StrictModel):
    """Settings shared by every stage."""

    categories: list[str | CategoryEntry] = Field(
        default_factory=lambda: list(CATEGORIES),
        description="Target categories, ids 1..C in this order (0 is background): names, or {name, coco} with the COCO "
                    "class a torchvision COCO model predicts it as. Default: the paper's six, which the built-in simulator "
                    "and detector know (data/README.md, 'Your own categories').",
    )
    device: str = Field("auto", description="Torch device: 'auto' (cuda when present, else cpu), 'cpu', 'cuda'.")
    precision: Precision = Field(
        "auto",
        description="Arithmetic of the built-in detector (training and inference): 'auto' = bf16 autocast where the "
                    "hardware runs it fast (CUDA, CPUs with AMX), else fp32. Like device, not part of cache keys.",
    )
    image_width: int = Field(160, ge=16, le=640, description="Default camera image width in pixels.")
    image_height: int = Field(120, ge=16, le=480, description="Default camera image height in pixels.")
    executor: ExecutorName = Field(
        "local",
        description="Where the units of collect, detect and score run: 'local' (this process, one after another) or "
                    "'ray' (Ray tasks on a cluster, see `ray:`; needs the [ray] extra). Tables are the same either way, "
                    "so like device it is not part of cache keys.",
    )
    ray: RaySettings = Field(default_factory=RaySettings, description="executor 'ray': the cluster and each task's resources.")

    @field_validator("categories")
    @classmethod
    def _a_category_set(cls, v: list[str | CategoryEntry]) -> list[str | CategoryEntry]:
        """Checked as a whole (names unique, COCO classes real); an entry without ``coco`` is kept as
        its plain name, so both spellings give one cache key (the default's stays the six names)."""
        entries = [e if isinstance(e, str) else e.model_dump() for e in v]
        try:
            category_set(entries)
        except CategoryError as e:
            raise ValueError(str(e)) from None
        return [e if isinstance(e, str) or e.coco is not None else e.name for e in v]

    @property
    def category_set(self) -> CategorySet:
        """The run's categories (curator.categories), what stages see as ``ctx.categories``."""
        return _category_set(tuple(e if isinstance(e, str) else (e.name, e.coco) for e in self.categories))


@lru_cache(maxsize=32)
def _category_set(entries: tuple) -> CategorySet:
    return category_set([e if isinstance(e, str) else {"name": e[0], "coco": e[1]} for e in entries])


class StageSpec(StrictModel):
    """One stage of a pipeline as written in the file (params validated by the stage type)."""

    name: str = Field(pattern=STAGE_NAME, description="Stage name; its outputs go to <workdir>/<name>/.")
    type: str = Field(description="Stage type (see `curator stages`).")
    params: dict[str, Any] = Field(default_factory=dict, description="The stage type's params.")
    inputs: list[str] = Field(default_factory=list, description="Names of the stages whose outputs this stage reads.")
    seed: int | None = Field(None, description="This stage's own seed (default: the pipeline's); repeated runs of a method use it.")
    executor: ExecutorName | None = Field(None, description="This stage's executor (default: settings.executor); "
                                          "'ray' applies to collect, detect and score.")
    ray: RaySettings | None = Field(None, description="This stage's Ray settings (default: settings.ray).")


class PipelineFile(StrictModel):
    """The top level of a pipeline YAML file."""

    workdir: str = Field(description="Folder for all stage outputs (a relative path is relative to the current directory, where `curator run` runs, as in runs/demo).")
    seed: int = Field(0, description="Seed of the whole run; the same config and seed give the same tables.")
    settings: Settings = Field(default_factory=Settings)
    stages: list[StageSpec] = Field(min_length=1)


@dataclass(frozen=True)
class Stage:
    """A validated stage: its spec, its type and its parsed params."""

    spec: StageSpec
    type: StageType
    params: StageParams

    @property
    def name(self) -> str:
        return self.spec.name

    @property
    def inputs(self) -> list[str]:
        return self.spec.inputs

    def seed(self, pipeline_seed: int) -> int:
        return pipeline_seed if self.spec.seed is None else self.spec.seed

    def executor(self, settings: Settings) -> tuple[ExecutorName, RaySettings]:
        """Where this stage's units run: its own executor and Ray settings, else the pipeline's.

        Stage types that do not split into units (``distributed`` False) always run locally.
        """
        name = self.spec.executor or settings.executor
        return (name if self.type.distributed else "local"), (self.spec.ray or settings.ray)


@dataclass(frozen=True)
class Pipeline:
    path: Path | None
    workdir: Path
    seed: int
    settings: Settings
    stages: list[Stage]  # topologically sorted

    def stage(self, name: str) -> Stage:
        for s in self.stages:
            if s.name == name:
                return s
        raise KeyError(f"no stage named {name!r}; stages: {', '.join(s.name for s in self.stages)}")

    def downstream(self, name: str) -> set[str]:
        """Names of the stages that depend (transitively) on ``name``, itself included."""
        out = {name}
        for s in self.stages:  # topological order: one pass suffices
            if any(i in out for i in s.inputs):
                out.add(s.name)
        return out

    def upstream(self, name: str) -> set[str]:
        """Names of the stages ``name`` depends on (transitively), itself included."""
        by_name = {s.name: s for s in self.stages}
        out, todo = set(), [name]
        while todo:
            n = todo.pop()
            if n not in out:
                out.add(n)
                todo.extend(by_name[n].inputs)
        return out


class PipelineError(ValueError):
    """A pipeline file that cannot run; ``problems`` lists each one with its place."""

    def __init__(self, source: str, problems: Sequence[str]):
        self.source = source
        self.problems = list(problems)
        lines = "\n".join(f"  - {p}" for p in self.problems)
        super().__init__(f"{source}: {len(self.problems)} problem(s):\n{lines}")


# ---------------------------------------------------------------------------------------------
# YAML with line numbers


def _line_index(node: yaml.Node, path: tuple = (), out: dict | None = None) -> dict[tuple, int]:
    """Map each path (keys / list indices) in a composed YAML tree to its 1-based line."""
    out = {} if out is None else out
    out[path] = node.start_mark.line + 1
    if isinstance(node, yaml.MappingNode):
        for k, v in node.value:
            key = k.value
            out[path + (key,)] = k.start_mark.line + 1
            _line_index(v, path + (key,), out)
            out[path + (key,)] = k.start_mark.line + 1
    elif isinstance(node, yaml.SequenceNode):
        for i, v in enumerate(node.value):
            _line_index(v, path + (i,), out)
    return out


def _format_path(path: Sequence[Any]) -> str:
    s = ""
    for p in path:
        s += f"[{p}]" if isinstance(p, int) else (f".{p}" if s else str(p))
    return s or "<top level>"


def _place(path: Sequence[Any], lines: dict[tuple, int]) -> str:
    """'stages[3].params.threshold (line 12)' - the nearest line known for the path."""
    p = tuple(path)
    while p and p not in lines:
        p = p[:-1]
    line = lines.get(p)
    return _format_path(path) + (f" (line {line})" if line else "")


def _did_you_mean(word: str, choices: Iterable[str]) -> str:
    """"; did you mean 'score'?" for a near miss among ``choices`` ('' when none is near)."""
    match = difflib.get_close_matches(word, [str(c) for c in choices], n=1, cutoff=0.6)
    return f"; did you mean {match[0]!r}?" if match else ""


def _members(annotation: Any) -> tuple[Any, ...]:
    """A union's members (``X | None`` -> X, None); any other annotation alone."""
    return typing.get_args(annotation) if typing.get_origin(annotation) in (Union, types.UnionType) else (annotation,)


def _as_model(annotation: Any) -> type[BaseModel] | None:
    """The pydantic model an annotation holds (``RosbagSourceParams | None`` -> RosbagSourceParams)."""
    models = [m for m in _members(annotation) if isinstance(m, type) and issubclass(m, BaseModel)]
    return models[0] if models else None


def _item_type(annotation: Any) -> Any:
    """The items' type of a list, tuple or dict annotation (Any when it has none)."""
    for member in _members(annotation):
        origin, args = typing.get_origin(member), typing.get_args(member)
        if origin is dict and len(args) == 2:
            return args[1]
        if origin in (list, tuple, set, frozenset) and args:
            return args[0]
    return Any


def _model_at(model: type[BaseModel] | None, loc: Sequence[Any]) -> type[BaseModel] | None:
    """The model (a nested block's too) that ``loc`` points into, following fields, list items and
    dict values; None where the path leaves the models (a union member's tag, say)."""
    annotation: Any = model
    for part in loc:
        m = _as_model(annotation)
        if m is not None:
            if part not in m.model_fields:
                return None
            annotation = m.model_fields[part].annotation
        else:
            annotation = _item_type(annotation)
    return _as_model(annotation)


def _unknown_key(key: Any, parent: tuple, model: type[BaseModel] | None, stage_type: str | None) -> str:
    """An unknown key's message: the near miss and the valid keys of its block (a nested block's too,
    which `curator stages` does not list)."""
    if model is None:
        return "unknown key (check the spelling; `curator stages` lists every param)"
    keys = list(model.model_fields)
    block = f" of {_format_path(parent)}" if parent else ""
    doc = f" (`curator stages {stage_type}` documents each)" if stage_type and not parent else ""
    return f"unknown key {key!r}{_did_you_mean(str(key), keys) or ';'} valid keys{block}: {', '.join(keys)}{doc}"


def _pydantic_problems(err: ValidationError, prefix: tuple, lines: dict[tuple, int], model: type[BaseModel] | None = None,
                       stage_type: str | None = None) -> list[str]:
    """Each error of ``err`` at its place; ``model`` (validated at ``prefix``) names the valid keys of a misspelt one."""
    problems = []
    for e in err.errors():
        loc = prefix + tuple(e["loc"])
        msg = e["msg"].removeprefix("Value error, ")
        if e["type"] == "extra_forbidden":
            msg = _unknown_key(e["loc"][-1], tuple(e["loc"][:-1]), _model_at(model, e["loc"][:-1]), stage_type)
        elif "input" in e and e["type"] not in ("missing",) and "got " not in msg and not isinstance(e["input"], dict):
            msg = f"{msg} (got {e['input']!r})"
        problems.append(f"{_place(loc, lines)}: {msg}")
    return problems


# ---------------------------------------------------------------------------------------------
# overrides


def parse_override(text: str) -> tuple[list[str], Any]:
    """'select.threshold=0.2' -> (['select', 'threshold'], 0.2); the value is parsed as YAML."""
    if "=" not in text:
        raise ValueError(f"override {text!r} must look like STAGE.PARAM=VALUE (e.g. select.threshold=0.2)")
    key, value = text.split("=", 1)
    parts = [p for p in key.strip().split(".") if p]
    if len(parts) < 2 and parts[:1] != ["seed"]:
        raise ValueError(f"override {text!r} must name a stage and a param: STAGE.PARAM=VALUE")
    return parts, yaml.safe_load(value)


def apply_overrides(raw: dict[str, Any], overrides: Sequence[str]) -> dict[str, Any]:
    """Set params from ``-s stage.param=value``; ``settings.x=`` and ``seed=`` set the top level."""
    for text in overrides:
        parts, value = parse_override(text)
        if parts == ["seed"]:
            raw["seed"] = value
            continue
        if parts[0] == "settings":
            target = raw.setdefault("settings", {})
            keys = parts[1:]
        else:
            stages = raw.get("stages") or []
            match = [s for s in stages if isinstance(s, dict) and s.get("name") == parts[0]]
            if not match:
                names = ", ".join(str(s.get("name")) for s in stages if isinstance(s, dict))
                raise ValueError(f"override {text!r}: no stage named {parts[0]!r}; stages: {names}")
            target = match[0].setdefault("params", {})
            keys = parts[1:]
        for k in keys[:-1]:
            target = target.setdefault(k, {})
        target[keys[-1]] = value
    return raw


# ---------------------------------------------------------------------------------------------
# validation


def _topological(stages: Sequence[Any]) -> list[Any]:
    """Stages (anything with ``name`` and ``inputs``) in dependency order, or the names along a
    cycle (strings); inputs that name no stage are left to the other checks."""
    by_name = {s.name: s for s in stages}
    order: list[Any] = []
    state: dict[str, int] = {}  # 1 visiting, 2 done
    stack: list[str] = []

    def visit(n: str) -> list[str] | None:
        if state.get(n) == 2:
            return None
        if state.get(n) == 1:
            return stack[stack.index(n):] + [n]
        state[n] = 1
        stack.append(n)
        for i in by_name[n].inputs:
            cyc = visit(i) if i in by_name and i != n else None
            if cyc:
                return cyc
        stack.pop()
        state[n] = 2
        order.append(by_name[n])
        return None

    for s in stages:
        cyc = visit(s.name)
        if cyc:
            return cyc
    return order


def _cycle_problem(cycle: list[str], indexed: Sequence[tuple[int, StageSpec]], lines: dict[tuple, int]) -> str:
    """The cycle at the input that closes it: its last stage lists the first as input."""
    i, spec = next((i, s) for i, s in indexed if s.name == cycle[-2])
    j = spec.inputs.index(cycle[-1])
    return (f"{_place(('stages', i, 'inputs', j), lines)}: stages form a cycle: {' -> '.join(cycle)} (each lists the next "
            f"as an input); drop one of these inputs")


def _upstream_names(specs: Sequence[StageSpec], targets: Iterable[str]) -> set[str]:
    """The names ``targets`` depend on (transitively), themselves included; unknown names are skipped."""
    by_name = {s.name: s for s in specs}
    out: set[str] = set()
    todo = [t for t in targets if t in by_name]
    while todo:
        n = todo.pop()
        if n not in out:
            out.add(n)
            todo.extend(i for i in by_name[n].inputs if i in by_name)
    return out


def _path_values(params: BaseModel, dotted: str) -> list[tuple[tuple, str]]:
    """(place under params, path) of each path a dotted param holds: one, a list or a {name: path} dict."""
    value: Any = params
    for part in dotted.split("."):
        value = getattr(value, part, None)
        if value is None:
            return []
    loc = tuple(dotted.split("."))
    if isinstance(value, (str, Path)):
        return [(loc, str(value))]
    if isinstance(value, dict):
        return [(loc + (k,), str(v)) for k, v in value.items()]
    return [(loc + (i,), str(v)) for i, v in enumerate(value)]


def _missing(path: str) -> str | None:
    """Why ``path`` (a file, a folder or a glob pattern) names nothing, or None when it does."""
    if glob.has_magic(path):
        return None if glob.glob(path) else "no file or folder matches the pattern"
    return None if Path(path).exists() else "no such file or folder"


def _path_problems(i: int, stage: Stage, lines: dict[tuple, int]) -> list[str]:
    """The outside files and folders a stage's params name (its type's ``paths``) that are not there.

    Paths resolve as the stages and sources open them: relative to the current directory."""
    problems = []
    for dotted in stage.type.paths:
        for loc, path in _path_values(stage.params, dotted):
            why = _missing(path)
            if why is None:
                continue
            where = "" if Path(path).is_absolute() else f" (relative paths are relative to the current directory, {Path.cwd()})"
            key = ".".join(str(p) for p in loc if isinstance(p, str))
            problems.append(f"{_place(('stages', i, 'params', *loc), lines)}: {why}: {path}{where}; correct the path "
                            f"(or set it with -s {stage.name}.{key}=PATH)")
    return problems


def _category_problems(settings: Settings, stages: Sequence[tuple[int, Stage]], lines: dict[tuple, int]) -> list[str]:
    """Stages that know only the paper's six categories (the simulator's ground truth, the built-in
    detector) in a pipeline whose settings.categories names others, each at its line."""
    categories = settings.category_set
    if categories.is_paper:
        return []
    problems = []
    for i, st in stages:
        why = st.type.categories(st.params)
        if why:
            problems.append(f"{_place(('stages', i, 'type'), lines)}: stage {st.name!r} ({st.type.name}) works with the "
                            f"paper's six categories only ({why}), but {_place(('settings', 'categories'), lines)} names "
                            f"[{categories.describe()}]; use a recording and a torchvision detector for these categories "
                            "(data/README.md, 'Your own categories'), or drop settings.categories")
    return problems


def _parsed_specs(raw_stages: Any) -> list[tuple[int, StageSpec]]:
    """The stages whose own keys parse, with their index (the others' problems are reported already)."""
    out = []
    for i, item in enumerate(raw_stages if isinstance(raw_stages, list) else []):
        try:
            out.append((i, StageSpec.model_validate(item)))
        except ValidationError:
            pass
    return out


def validate_pipeline(raw: Any, source: str = "<pipeline>", lines: dict[tuple, int] | None = None,
                      base_dir: Path | None = None, workdir: str | Path | None = None,
                      check_paths: bool = True, to: Collection[str] = ()) -> Pipeline:
    """Validate a parsed pipeline mapping; raise PipelineError listing every problem at once.

    ``check_paths`` refuses outside files and folders that are not there (recordings, checkpoints,
    annotation files); with ``to`` (the stages a run stops after), only those of the stages they
    need, so a run that stops before an import does not wait for the annotators' file.
    """
    lines = lines or {}
    if not isinstance(raw, dict):
        raise PipelineError(source, ["the file must be a mapping with keys workdir, seed, settings, stages"])
    raw = dict(raw)
    if workdir is not None:
        raw["workdir"] = str(workdir)
    problems: list[str] = []
    top: PipelineFile | None = None
    try:
        top = PipelineFile.model_validate(raw)
        indexed = list(enumerate(top.stages))
    except ValidationError as e:  # the stages that parse are still checked, so every problem is reported at once
        problems += _pydantic_problems(e, (), lines, PipelineFile)
        indexed = _parsed_specs(raw.get("stages"))
    specs = [spec for _, spec in indexed]

    stage_types = load_stages()
    stages: list[tuple[int, Stage]] = []
    names = [s.get("name") if isinstance(s, dict) else None for s in raw.get("stages") or []]
    for i, spec in indexed:
        if names.count(spec.name) > 1 and names.index(spec.name) != i:
            first = names.index(spec.name)
            problems.append(f"{_place(('stages', i, 'name'), lines)}: duplicate stage name {spec.name!r} (also "
                            f"{_place(('stages', first, 'name'), lines)}); each stage writes to <workdir>/<name>/, so "
                            f"rename one")
        st = stage_types.get(spec.type)
        if st is None:
            problems.append(f"{_place(('stages', i, 'type'), lines)}: unknown stage type {spec.type!r}"
                            f"{_did_you_mean(spec.type, stage_types) or ';'} known types: {', '.join(stage_types)}")
            continue
        if spec.executor == "ray" and not st.distributed:
            distributed = ", ".join(n for n, t in stage_types.items() if t.distributed)
            problems.append(f"{_place(('stages', i, 'executor'), lines)}: stage type {spec.type!r} runs in one process; "
                            f"executor 'ray' applies to {distributed} (drop the key)")
        try:
            params = st.params.model_validate(spec.params)
        except ValidationError as e:
            problems.extend(_pydantic_problems(e, ("stages", i, "params"), lines, st.params, st.name))
            continue
        stages.append((i, Stage(spec=spec, type=st, params=params)))

    known = [n for n in names if isinstance(n, str)]
    indexed = [(i, spec) for i, spec in indexed if names.index(spec.name) == i]  # a duplicate's graph checks would mislead
    for i, spec in indexed:
        for j, inp in enumerate(spec.inputs):
            if inp == spec.name:
                problems.append(f"{_place(('stages', i, 'inputs', j), lines)}: stage {spec.name!r} lists itself as input")
            elif inp not in known:
                st = stage_types.get(spec.type)
                hint = _did_you_mean(inp, [n for n in known if n != spec.name])
                if st and st.needs:
                    prod = sorted({p for t in st.needs for p in producers_of(t)})
                    if prod:
                        hint += f"{' Else' if hint else ';'} add a stage named {inp!r} (of type {' or '.join(prod)}) that produces it"
                problems.append(
                    f"{_place(('stages', i, 'inputs', j), lines)}: input {inp!r} of stage {spec.name!r} is not a stage in this file{hint}"
                )
    by_name = {s.name: s for i, s in stages if names.index(s.name) == i}
    for i, s in indexed:
        st = by_name.get(s.name)
        if st is None or any(inp not in by_name for inp in s.inputs):
            continue
        available = {t for inp in s.inputs for t in by_name[inp].type.outputs}
        for table in st.type.needs:
            if table not in available:
                prod = producers_of(table)
                problems.append(
                    f"{_place(('stages', i, 'inputs'), lines)}: stage {s.name!r} ({s.type}) needs table {table!r} "
                    f"but none of its inputs produces it; add an input from a stage of type {' or '.join(prod) or '?'}"
                )
    cycle = _topological([s for _, s in indexed])
    if cycle and isinstance(cycle[0], str):
        problems.append(_cycle_problem(cycle, indexed, lines))
    if top is not None:
        problems.extend(_category_problems(top.settings, stages, lines))
    if check_paths:
        needed = _upstream_names(specs, to) if to else set(by_name)
        for i, st in stages:
            if st.name in needed:
                problems.extend(_path_problems(i, st, lines))
    if problems or top is None:
        raise PipelineError(source, problems)

    order = _topological([st for _, st in stages])
    wd = Path(top.workdir)
    if not wd.is_absolute() and base_dir is not None and workdir is None:
        wd = base_dir / wd
    return Pipeline(path=None, workdir=wd, seed=top.seed, settings=top.settings, stages=order)


def load_pipeline(path: str | Path, overrides: Sequence[str] = (), workdir: str | Path | None = None,
                  check_paths: bool = True, to: Collection[str] = ()) -> Pipeline:
    """Read, override and validate a pipeline YAML file (``check_paths`` and ``to``: see validate_pipeline).

    A relative ``workdir`` in the file is relative to the current directory (where `curator run`
    is called), like every other path a user types.
    """
    path = Path(path)
    source = str(path)
    try:
        text = path.read_text()
    except OSError as e:
        raise PipelineError(source, [f"cannot read the file: {e.strerror}"]) from None
    try:
        node = yaml.compose(text, Loader=yaml.SafeLoader)
        raw = yaml.safe_load(text)
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        where = f"line {mark.line + 1}, column {mark.column + 1}: " if mark else ""
        problem = getattr(e, "problem", None) or str(e)
        raise PipelineError(source, [f"{where}malformed YAML: {problem}"]) from None
    lines = _line_index(node) if node is not None else {}
    if raw is None:
        raise PipelineError(source, ["the file is empty"])
    try:
        if isinstance(raw, dict):
            raw = apply_overrides(raw, overrides)
    except ValueError as e:
        raise PipelineError(source, [str(e)]) from None
    p = validate_pipeline(raw, source=source, lines=lines, workdir=workdir, check_paths=check_paths, to=to)
    return Pipeline(path=path, workdir=p.workdir, seed=p.seed, settings=p.settings, stages=p.stages)


# ---------------------------------------------------------------------------------------------
# JSON Schema


def pipeline_json_schema() -> dict[str, Any]:
    """JSON Schema of pipeline files: stages as a union discriminated by ``type``."""
    variants = []
    # only curator's own stage types (tests register throwaway ones in the same registry)
    for st in (t for t in load_stages().values() if t.fn.__module__.startswith("curator.stages.")):
        model_name = "Stage_" + re.sub(r"\W", "_", st.name)
        variants.append(
            create_model(
                model_name,
                __config__=ConfigDict(extra="forbid"),
                __doc__=st.summary or f"Stage of type {st.name}.",
                name=(str, Field(pattern=STAGE_NAME)),
                type=(Literal[st.name], ...),  # type: ignore[valid-type]
                params=(st.params, Field(default_factory=st.params)),
                inputs=(list[str], Field(default_factory=list)),
                seed=(int | None, Field(None)),
            )
        )
    union = Annotated[Union[tuple(variants)], Field(discriminator="type")]  # type: ignore[valid-type]
    model = create_model(
        "CuratorPipeline",
        __config__=ConfigDict(extra="forbid"),
        __doc__=PipelineFile.__doc__,
        workdir=(str, Field(description=PipelineFile.model_fields["workdir"].description)),
        seed=(int, Field(0, description=PipelineFile.model_fields["seed"].description)),
        settings=(Settings, Field(default_factory=Settings)),
        stages=(list[union], Field(min_length=1)),  # type: ignore[valid-type]
    )
    schema = model.model_json_schema()
    schema["$schema"] = "https://json-schema.org/draft/2020-12/schema"
    schema["title"] = "curator pipeline"
    return schema
