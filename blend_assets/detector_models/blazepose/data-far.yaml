name: blazepose-detector-fit
poses: {source: sampler, noise_scale: 1.0, split: training}
camera:
  distance_m: [0.4, 2.5]
  views_per_scene: 4
