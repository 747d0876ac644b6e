"""What can be seen: the Embree ray caster, exact ground-truth passes and flags, the z-buffer.

Its public names, by module, are the table below (imported on first use).
"""
from pipeline import exports_of, lazy_exports

__getattr__, __dir__, __all__ = lazy_exports(__name__, exports_of({
    "raycast": "RayCaster RayHits",
    "ground_truth": "GroundTruthImages PointFlags INSTANCE_IDS render_passes vertex_visibility point_flags",
    "zbuffer": "Raster rasterize visible_vertices",
    "refit": "RefitScene embree refit_available",
    "frustum": "pixel_mask",
}))
