"""Plant models of the simulated ECU, chosen by ``SimConfig.model``.

``model_class(name)`` resolves a name through a lazy table, so a model's module is
imported only when it is used.
"""

from __future__ import annotations

import importlib

from sim.models.base import PlantModel

_MODELS: dict[str, tuple[str, str]] = {
    "throttle": ("sim.models.throttle", "ThrottleModel"),
    "loop": ("sim.models.loop", "LoopModel"),
}


def model_class(name: str) -> type[PlantModel]:
    """Return the plant model class called ``name`` (``"throttle"`` or ``"loop"``).

    Raises
    ------
    KeyError
        If there is no such model.
    """
    try:
        module_name, class_name = _MODELS[name]
    except KeyError:
        raise KeyError(f"unknown model {name!r}; known: {', '.join(_MODELS)}") from None
    return getattr(importlib.import_module(module_name), class_name)


__all__ = ["PlantModel", "model_class"]
