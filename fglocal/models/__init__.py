"""Pose models: what an agent's frame may do, and how the pipeline parameterises it.

``get_model("6dof")`` / ``get_model("4dof")`` / ``get_model("planar")`` return the model objects
the pipeline takes; a new model is one subclass of :class:`Model` registered in :data:`MODELS`.
"""

from __future__ import annotations

from fglocal.errors import InputError
from fglocal.models.base import Model
from fglocal.models.gravity_aligned import GravityAligned
from fglocal.models.planar import Planar
from fglocal.models.pose6 import Pose6

#: The model a solve uses unless told otherwise (the paper's problem).
DEFAULT_MODEL = "6dof"
#: Every model by name, with its default settings.
MODELS: dict[str, Model] = {model.name: model for model in (Pose6(), GravityAligned(), Planar())}
MODEL_NAMES = tuple(MODELS)


def get_model(model: str | Model) -> Model:
    """The model named ``model`` (or ``model`` itself when it is one).

    Raises:
        InputError: an unknown name (the message lists the known ones).
    """
    if isinstance(model, Model):
        return model
    if isinstance(model, str) and model in MODELS:
        return MODELS[model]
    shown = repr(model) if isinstance(model, str) else type(model).__name__
    raise InputError(f"model must be one of {', '.join(MODELS)} (or a fglocal.Model), got {shown[:60]}")


__all__ = ["DEFAULT_MODEL", "MODELS", "MODEL_NAMES", "GravityAligned", "Model", "Planar", "Pose6", "get_model"]
