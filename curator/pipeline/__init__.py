"""The staged pipeline engine: config models, stage registry, runner, cache keys, manifests."""

from curator.pipeline.config import Pipeline, PipelineError, Settings, load_pipeline, validate_pipeline
from curator.pipeline.context import StageContext, StageInputError
from curator.pipeline.registry import StageParams, StageType, follows_categories, load_stages, stage

__all__ = [
    "Pipeline",
    "PipelineError",
    "Settings",
    "StageContext",
    "StageInputError",
    "StageParams",
    "StageType",
    "follows_categories",
    "load_pipeline",
    "load_stages",
    "stage",
    "validate_pipeline",
]
