"""Deterministic scene simulator: what each device of the trolley would see, with ground truth.

- ``params``  ground-truth parameters (trolley, cameras, depth camera, scene)
- ``scene``   seeded greenhouse row: plants, leaves, pots with QR labels, pipes (``Scene.generate``)
- ``mesh``    triangle meshes and the flat triangle soup; ``raster``: numpy z-buffer rasteriser
- ``render``  colour / ToF / depth-camera images and ``render_trigger``; ``truth``: masks and sightings
- ``sources`` ``source(index)`` callables for the fake devices; ``output``: files of ``rigd sim scene``
- ``labels``  QR label textures; ``noise``: seeded texture and noise streams
- ``board``   the two-layer calibration board (``rigd sim board``)
- ``presets`` ``clean`` / ``greenhouse`` and ``GreenhouseParams``; ``greenhouse``: its geometry;
  ``effects``: its light, camera and ToF artefacts

See docs/simulator.md.
"""
