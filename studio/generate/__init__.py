"""``hmr-studio generate``: close-range occlusion datasets at scale (see docs/generate.md).

Modules, in the order a sample flows through them:

* :mod:`~studio.generate.config`  the YAML config (typed dataclasses, embedded defaults, validation)
* :mod:`~studio.generate.sample`  draw sample ``(seed, index)``: a scene spec and its occluders (no bpy)
* :mod:`~studio.generate.worker`  build, render and label one sample in Blender; its files as bytes
* :mod:`~studio.generate.engines` where samples run: a local process pool or Ray tasks
* :mod:`~studio.generate.layout`  the dataset folder: atomic sample folders, failures, resume
* :mod:`~studio.generate.coco`, :mod:`~studio.generate.labels`, :mod:`~studio.generate.card`
  the dataset-level files rebuilt from the sample folders (COCO keypoints, labels.npz, README card)
* :mod:`~studio.generate.run`     the driver: plan, run an engine, write, rebuild the index
* :mod:`~studio.generate.cli`     the ``generate`` subcommand

Only :mod:`worker` imports bpy (inside the worker processes); the driver never does.
"""
