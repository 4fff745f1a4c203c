"""Registry of predictor methods (CLI `--method` names) -> "module:Class", imported lazily.

A missing or broken module only makes its own method unavailable.
"""

from __future__ import annotations

import importlib
import inspect
from typing import Any

METHODS: dict[str, str] = {
    "poe": "poe_predictor.product_of_experts:PoEPredictor",
    "poe_local": "poe_predictor.product_of_experts:PoELocalPredictor",
    "global": "poe_predictor.product_of_experts:GlobalPredictor",
    "global_contact": "poe_predictor.product_of_experts:GlobalContactPredictor",
    "global_param": "poe_predictor.product_of_experts:GlobalParamPredictor",
    "poe_param": "poe_predictor.product_of_experts:PoEParamPredictor",
    "lwpr": "poe_predictor.regression:LWPRPredictor",
    "knn": "poe_predictor.regression:KNNPredictor",
    "physics": "poe_predictor.physics:PhysicsPredictor",
    "physics_poe": "poe_predictor.physics:PhysicsPoEPredictor",
}
DEFAULT_METHOD = "poe"


class UnknownMethodError(ValueError):
    """A method name that is not in the registry (or whose class cannot be imported)."""


def method_names() -> list[str]:
    return list(METHODS)


def predictor_class(method: str) -> type:
    """The predictor class of a method name."""
    if method not in METHODS:
        raise UnknownMethodError(f"method: unknown method {method!r} (expected one of {', '.join(METHODS)})")
    module_name, _, class_name = METHODS[method].partition(":")
    try:
        module = importlib.import_module(module_name)
        return getattr(module, class_name)
    except (ImportError, AttributeError) as exc:
        raise UnknownMethodError(f"method: {method!r} is not available ({METHODS[method]}: {exc})") from exc


def make_predictor(method: str, **params: Any) -> Any:
    """A new predictor of the method; params it does not take (e.g. temperature for poe) are dropped,
    None values are left at the class defaults."""
    cls = predictor_class(method)
    accepted = inspect.signature(cls.__init__).parameters
    kwargs = {k: v for k, v in params.items() if k in accepted and v is not None}
    return cls(**kwargs)
