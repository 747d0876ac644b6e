"""The closed loop: active measurement, the episode set-up, detectors and estimators by name.

Its public names, by module, are the table below (imported on first use).
"""
from pipeline import exports_of, lazy_exports

__getattr__, __dir__, __all__ = lazy_exports(__name__, exports_of({
    "closed_loop": "ClosedLoop LoopConfig Episode Stage",
    "active_measurement": "ViewCandidate TouchChoice candidate_views score_views choose_view choose_touch_target",
    "episode": "EpisodeOptions EpisodeSetup set_up_episode episode_spec start_view support_hint make_detector make_estimator",
    "localise": "Localisation localise_person placed_body static_map",
    "registry": "DETECTORS ESTIMATORS Registry RegistryError",
    "information": "InformationSelector joint_state normal_observations view_gain spread_points",
    "am_rules": "AM_RULES DEFAULT_AM_RULE SampleMeshes choose_vertices paper_code_draws",
}))
