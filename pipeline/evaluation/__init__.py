"""Evaluation suites that reproduce the seed paper's tables on exact ground truth (no bpy).

- ``cases``: the seeded, fixed case lists of every suite (scene specs, starts, subjects).
- ``occlusion``: Table I analogue: one given image, simulated measured vertices, RM/AM × CS/SF.
- ``episodes``: Tables II/III analogue and the two scenarios: closed-loop episodes to table rows.
- ``metrics``: joint errors, MPJPE, PA-MPJPE, the per-joint error table; the paper's metric (14 LSP joints).
- ``calibration``: e²/σ², coverage, reliability diagram, Spearman(σ, error), min-of-S of an estimate's samples.
- ``stats``: bootstrap confidence intervals, mean ± std.
- ``tables``: aggregation into the paper's table layouts, with the paper's numbers beside ours.
- ``figures``: error against n, per-joint bars per sensor combination.
- ``report``: an episode's ``metrics.json``, ``report.md`` and figures (``hmr-studio demo``).

``studio.evaluate`` runs them against the studio's worlds (Blender only where RGB is needed).
"""
from pipeline import exports_of, lazy_exports

__getattr__, __dir__, __all__ = lazy_exports(__name__, exports_of({
    "cases": "Case SUITES make_case suite_indices",
    "occlusion": "OcclusionResult evaluate_case",
    "episodes": "ROWS episode_record stage_metrics stage_calibration params_record params_from_record",
    "metrics": "TABLE_JOINTS LSP14_JOINTS error_table mpjpe pa_mpjpe joint_errors mpjpe_paper pa_mpjpe_paper abs_error_paper",
    "calibration": "LEVELS calibration_record summarise_calibration spearman",
    "stats": "Interval bootstrap_ci mean_std",
    "tables": "summarise results_markdown headline",
    "figures": "suite_figures calibration_figure",
    "report": "write_episode_report atomic_savefig",
}))
