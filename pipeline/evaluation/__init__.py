"""Evaluation suites that reproduce the seed paper's tables on exact ground truth (no bpy).

- ``stats``: bootstrap confidence intervals, mean ± std.
- ``cases``: the seeded, fixed case lists of every suite (scene specs, starts, subjects).
- ``occlusion``: Table I analogue: one given image, simulated measured vertices, RM/AM × CS/SF.
- ``episodes``: Tables II/III analogue and the two scenarios: closed-loop episodes to table rows.
- ``tables``: aggregation into the paper's table layouts, with the paper's numbers beside ours.
- ``figures``: error against n, per-joint bars per sensor combination.

``studio.evaluate`` runs them against the studio's worlds (Blender only where RGB is needed).
"""
