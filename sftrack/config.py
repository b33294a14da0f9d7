"""Validation shared by the configuration dataclasses: a bad value fails on construction with a
sentence naming it."""

from __future__ import annotations


def require(condition: bool, message: str) -> None:
    """Raise ValueError(message) unless ``condition`` holds."""
    if not condition:
        raise ValueError(message)


def require_field(config: object, condition: bool, name: str, rule: str) -> None:
    """Raise ``ValueError("ClassName.name must be RULE, got VALUE")`` unless ``condition`` holds."""
    if not condition:
        raise ValueError(f"{type(config).__name__}.{name} must be {rule}, "
                         f"got {getattr(config, name)!r}")


def require_fractions(config: object, names: tuple[str, ...]) -> None:
    """Each named field of ``config`` must lie in [0, 1]."""
    for name in names:
        value = getattr(config, name)
        require(0.0 <= value <= 1.0, f"{name} must lie in [0, 1], got {value!r}")
