"""The registry's default model sets, by name (each model module puts itself in some of them).

``pipeline`` (``run_snapshot``'s default), ``validate``, ``demo``, ``batch`` and ``shortcut``
(the fast ones)."""

DEFAULTS = frozenset({"pipeline", "validate", "demo"})
FAST = frozenset({"batch", "shortcut"})
#: Which parcels a model on the voxel grid includes (the report's model table).
VOXEL_PARCELS = "all (voxel grid)"
