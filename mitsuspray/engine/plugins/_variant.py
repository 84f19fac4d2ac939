"""One plugin class per Mitsuba variant: Mitsuba's base classes depend on the variant set."""

from __future__ import annotations

import functools


def per_variant(factory):
    """Decorate ``factory(mi) -> class`` so it builds the class once per ``mi.variant()``."""
    classes: dict[str, type] = {}

    @functools.wraps(factory)
    def get(mi):
        variant = mi.variant()
        if variant not in classes:
            classes[variant] = factory(mi)
        return classes[variant]

    return get
