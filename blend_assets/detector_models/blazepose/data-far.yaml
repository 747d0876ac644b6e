name: blazepose-detector-fit
poses: {source: sampler, noise_scale: 1.0, split: training}
camera:
  distance_m: [0.4, 2.5]
  views_per_scene: 4
sensors:
  render: {samples: 16, denoise_prefilter: accurate}  # the renders the committed model was fitted on (generate's default before session 12)
