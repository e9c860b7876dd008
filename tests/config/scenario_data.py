"""A small valid scenario mapping and a helper to edit it (tests of config/)."""

from __future__ import annotations

import copy

BASE = {
    "scenario": {"duration": 30.0, "dt": 0.1},
    "usv": {"position": [0.0, 0.0, 0.0]},
    "hrov": {"position": [0.0, 0.0, -15.0], "route": [[0.0, 0.0], [100.0, 0.0]],
             "speed": 1.2},
    "obstacle": [
        {"length": 6.0, "beam": 3.0, "draft": 1.5, "speed": 0.6, "heading_deg": 180.0,
         "position": [40.0, 0.0, 0.0]}
    ],
}  # fmt: skip


def mutate(**paths) -> dict:
    """BASE with dotted-path edits; a value of ``...`` deletes the key."""
    data = copy.deepcopy(BASE)
    for path, value in paths.items():
        *parents, leaf = path.split("__")
        node = data
        for p in parents:
            node = node[int(p)] if p.isdigit() else node.setdefault(p, {})
        if value is ...:
            del node[leaf]
        else:
            node[leaf] = value
    return data
